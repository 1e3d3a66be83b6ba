//! The CI-sized soak (the 30-minute runs by hand are in docs/results/soak.md, made with
//! ops/bench/soak.py): a smoke fleet of two actors and an evaluator on shm trains for two
//! minutes while every process of it (the supervisor and everything below it in /proc) is
//! sampled every 10 s — RSS, open fds, threads, the /dev/shm files it maps or holds open and
//! iceoryx2's records under /tmp/iceoryx2 it holds open. After the warm-up no process may
//! restart or grow its RSS, fds or threads beyond a bound, the fleet's files may not grow and
//! the learner must keep updating; after a clean stop none of the fleet's files may be left. Bounds on growth, not on speed: a slow
//! machine makes fewer updates, not a failure.

use crate::fleet_support::launch_args;
use pickfleet_tests::{Fleet, scrape, status_field};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Length of the soak, from the learner's first update.
const SOAK: Duration = Duration::from_secs(120);
/// Between samples.
const EVERY: Duration = Duration::from_secs(10);
/// Samples before this are warm-up: torch's allocator, the first checkpoints, the evaluator's
/// first round and the shm services reach their steady size in the first seconds of training.
const WARM_UP: Duration = Duration::from_secs(40);
/// Open fds a process may gain after the warm-up (a log file or socket opened late); a leak of
/// one per chunk, update or checkpoint passes it within seconds.
const FD_SLACK: usize = 3;
/// Threads a process may gain after the warm-up; a thread per chunk, update, checkpoint or
/// evaluation passes it within seconds.
const THREAD_SLACK: u64 = 4;
/// RSS a process may gain from the first half of the counted samples to the second, in KiB, by
/// `ops/bench/soak.py`'s rule ([`rss_growth`]). Measured (docs/results/soak.md, this smoke fleet
/// on a two-core machine): after the warm-up the learner moves within 2.5 MB at a load average of
/// 10–45 and creeps by up to 10 MB on a quiet machine (577 updates: torch's allocator settling,
/// as in the first half hour of the long soaks), every other process within 1 MB. In those 80 s
/// the learner takes in at least one 8-step chunk of about 55 KiB on the wire (32×32 RGB-D and
/// step records) per update, and makes 105 updates at a load average of 10–45, 550 on a quiet
/// machine: keeping each chunk as received adds 6–30 MB (about half of it from one half to the
/// next), keeping it decoded into tensors several times that, and keeping a weights frame
/// (about 530 KiB at smoke sizes) per update or per evaluation over 50 MB.
const RSS_SLACK_KIB: u64 = 8 * 1024;

/// Growth of RSS over the counted samples `after` (in time order), robust to where one sample
/// falls, as `ops/bench/soak.py` measures it: split at the middle, the rise of the second half's
/// lowest RSS over the first half's lowest and the rise of its highest over the first half's
/// highest, and the smaller of the two. A leak raises both; a sample that lands inside an update
/// raises only the highest, one that lands between two lowers only the lowest.
fn rss_growth(after: &[&Sample]) -> u64 {
    let (first, second) = after.split_at(after.len() / 2);
    let range = |half: &[&Sample]| {
        let rss = half.iter().map(|s| s.rss_kib);
        (rss.clone().min().unwrap_or(0), rss.max().unwrap_or(0))
    };
    let ((low_1, high_1), (low_2, high_2)) = (range(first), range(second));
    low_2.saturating_sub(low_1).min(high_2.saturating_sub(high_1))
}

/// One sample of one process.
#[derive(Debug, Clone)]
struct Sample {
    pid: u32,
    rss_kib: u64,
    fds: usize,
    threads: u64,
}

/// Every live process at or below `root` in the process tree.
fn tree_of(root: u32) -> Vec<u32> {
    let mut parents: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    for entry in std::fs::read_dir("/proc").expect("/proc").filter_map(Result::ok) {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        let fields: Vec<&str> =
            stat.rsplit_once(") ").map(|(_, rest)| rest.split(' ').collect()).unwrap_or_default();
        if let (Some(state), Some(ppid)) = (fields.first(), fields.get(1))
            && *state != "Z"
            && let Ok(ppid) = ppid.parse()
        {
            parents.entry(ppid).or_default().push(pid);
        }
    }
    let (mut found, mut todo) = (Vec::new(), vec![root]);
    while let Some(pid) = todo.pop() {
        found.push(pid);
        todo.extend(parents.get(&pid).into_iter().flatten());
    }
    found
}

/// `launch`, `learner`, `actor-0`, `evaluator-0`, … from the command line.
fn role(pid: u32) -> Option<String> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let argv: Vec<String> = cmdline
        .split(|b| *b == 0)
        .filter(|a| !a.is_empty())
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let mut name = argv.get(1)?.clone();
    if let Some(at) = argv.iter().position(|a| a == "--id") {
        name = format!("{name}-{}", argv.get(at + 1)?);
    }
    Some(name)
}

/// Where iceoryx2 keeps its shared memory and its node and service records (its defaults).
const SHARED: [&str; 2] = ["/dev/shm/", "/tmp/iceoryx2/"];

/// A sample of `pid`, and the /dev/shm and /tmp/iceoryx2 files it maps or holds open; `None`
/// if it ended.
fn sample(pid: u32) -> Option<(Sample, BTreeSet<PathBuf>)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).ok()?;
    let shared = |path: &str| {
        let path = path.trim().trim_end_matches(" (deleted)");
        SHARED.iter().any(|dir| path.starts_with(dir)).then(|| PathBuf::from(path))
    };
    // Address, permissions, offset, device, inode, then the path (padded, may hold spaces).
    let mut files: BTreeSet<PathBuf> = maps
        .lines()
        .filter_map(|l| l.splitn(6, char::is_whitespace).nth(5))
        .filter_map(shared)
        .collect();
    let mut fds = 0;
    for fd in std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.filter_map(Result::ok) {
        fds += 1;
        if let Ok(target) = std::fs::read_link(fd.path()) {
            files.extend(shared(&target.to_string_lossy()));
        }
    }
    let sample = Sample {
        pid,
        rss_kib: status_field(&status, "VmRSS:")?,
        fds,
        threads: status_field(&status, "Threads:")?,
    };
    Some((sample, files))
}

#[test]
fn a_two_minute_shm_fleet_grows_no_memory_fds_threads_or_shared_memory_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let extra = [
        "learner.total_env_steps=0".to_string(),
        "learner.max_secs=0".to_string(),
        "fleet.evaluators=1".to_string(),
    ];
    let fleet = Fleet::start(&launch_args(dir.path(), "shm", 2, &extra));
    let learner = fleet.metrics_url("learner", Duration::from_secs(120));
    let deadline = Instant::now() + Duration::from_secs(180);
    while scrape(&learner, "pickfleet_learner_updates_total") < 1.0 {
        assert!(Instant::now() < deadline, "no update within 3 minutes");
        std::thread::sleep(Duration::from_millis(200));
    }

    // role -> (time, sample) for every sample; at each sample time the number of the fleet's
    // files and the learner's updates; every file of the fleet seen.
    let mut history: BTreeMap<String, Vec<(Duration, Sample)>> = BTreeMap::new();
    let mut fleet_at: Vec<(Duration, usize, f64)> = Vec::new();
    let mut seen = BTreeSet::new();
    let started = Instant::now();
    loop {
        let at = started.elapsed();
        let (mut files, mut line) = (BTreeSet::new(), String::new());
        for pid in tree_of(fleet.pid()) {
            let (Some(name), Some((s, f))) = (role(pid), sample(pid)) else { continue };
            line += &format!(" {name}:{}KiB/{}fd/{}t", s.rss_kib, s.fds, s.threads);
            history.entry(name).or_default().push((at, s));
            files.extend(f);
        }
        let updates = scrape(&learner, "pickfleet_learner_updates_total");
        eprintln!("soak t={:>3}s updates {updates} shm files {}{line}", at.as_secs(), files.len());
        fleet_at.push((at, files.len(), updates));
        seen.extend(files);
        if at >= SOAK {
            break;
        }
        std::thread::sleep(EVERY.saturating_sub(started.elapsed() - at));
    }

    let roles: Vec<&str> = history.keys().map(String::as_str).collect();
    assert_eq!(roles, ["actor-0", "actor-1", "evaluator-0", "launch", "learner"], "{history:#?}");
    let mut report = Vec::new();
    for (name, samples) in &history {
        let pids: BTreeSet<u32> = samples.iter().map(|(_, s)| s.pid).collect();
        assert_eq!(pids.len(), 1, "{name} restarted during the soak: {samples:?}");
        let after: Vec<&Sample> =
            samples.iter().filter(|(at, _)| *at >= WARM_UP).map(|(_, s)| s).collect();
        assert!(after.len() >= 6, "{name}: too few samples after the warm-up: {samples:?}");
        let base = after[0];
        let rss_grew = rss_growth(&after);
        let fds_max = after.iter().map(|s| s.fds).max().unwrap_or(0);
        let threads_max = after.iter().map(|s| s.threads).max().unwrap_or(0);
        report.push(format!(
            "{name}: RSS {} KiB, +{rss_grew} from the first half to the second, fds {} -> max \
             {fds_max}, threads {} -> max {threads_max}",
            base.rss_kib, base.fds, base.threads
        ));
        assert!(
            rss_grew <= RSS_SLACK_KIB,
            "{name}: RSS grew by {rss_grew} KiB from the first half of the counted samples to the \
             second: {samples:?}"
        );
        assert!(
            fds_max <= base.fds + FD_SLACK,
            "{name}: open fds grew from {} to {fds_max} after the warm-up: {samples:?}",
            base.fds
        );
        assert!(
            threads_max <= base.threads + THREAD_SLACK,
            "{name}: threads grew from {} to {threads_max} after the warm-up: {samples:?}",
            base.threads
        );
    }
    let after: Vec<(usize, f64)> =
        fleet_at.iter().filter(|(at, ..)| *at >= WARM_UP).map(|(_, n, u)| (*n, *u)).collect();
    eprintln!(
        "soak: fleet (shm files, updates) after the warm-up {after:?}\n{}",
        report.join("\n")
    );
    let (files_first, updates_first) = after[0];
    let (_, updates_last) = after[after.len() - 1];
    assert!(files_first > 0, "the fleet holds no /dev/shm or iceoryx2 file: {fleet_at:?}");
    assert!(
        after.iter().all(|(n, _)| *n <= files_first),
        "the fleet's /dev/shm and iceoryx2 files grew after the warm-up: {fleet_at:?}"
    );
    assert!(updates_last > updates_first, "the learner stopped updating: {fleet_at:?}");

    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "the fleet did not stop cleanly: {status}");
    let left: Vec<&PathBuf> = seen.iter().filter(|f| f.exists()).collect();
    assert!(left.is_empty(), "files of the stopped fleet are left: {left:?}");
}

#[test]
fn rss_growth_by_halves_ignores_one_sample_inside_an_update_and_catches_a_leak() {
    let at = |rss: &[u64]| -> Vec<Sample> {
        rss.iter().map(|&rss_kib| Sample { pid: 1, rss_kib, fds: 0, threads: 0 }).collect()
    };
    let refs = |s: &[Sample]| -> u64 { rss_growth(&s.iter().collect::<Vec<_>>()) };
    // The CI failure: a low sample first, a high one last, level otherwise.
    let flat =
        at(&[487_476, 487_364, 492_228, 491_660, 496_596, 495_104, 495_376, 494_616, 497_152]);
    assert_eq!(refs(&flat), 497_152 - 492_228);
    // One spike inside an update in the second half raises only the highest.
    let spike = at(&[100, 100, 100, 100, 100, 20_100, 100, 100]);
    assert_eq!(refs(&spike), 0);
    // A leak of 1 MiB per sample raises both.
    let leak: Vec<u64> = (0..9).map(|i| 400_000 + i * 1024).collect();
    assert!(refs(&at(&leak)) >= 4 * 1024, "{}", refs(&at(&leak)));
}
