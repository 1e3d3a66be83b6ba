//! `bench fanin` run tiny (2 actor threads, 1 s) on mem and shm: the JSON report's fields are
//! present and consistent. Not a timed test: only counts and orderings are checked.

use super::fanin::FaninArgs;
use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: FaninArgs,
}

fn tiny(transport: &str) -> serde_json::Value {
    let argv = ["bench", "--transport", transport, "--actors", "2", "--rate", "20", "--secs", "1"];
    let cli = Cli::try_parse_from(argv.iter().chain(&["--threads", "--drain-secs", "20"]))
        .expect("the bench's flags parse");
    cli.args.report().expect("the tiny fan-in bench runs")
}

fn check(report: &serde_json::Value, transport: &str) {
    assert_eq!(report["transport"], transport, "{report}");
    assert_eq!(report["actors_as"], "threads");
    let runs = report["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 1, "{report}");
    let run = &runs[0];
    let num = |key: &str| run[key].as_f64().unwrap_or_else(|| panic!("{key} in {run}"));
    assert_eq!(num("actors"), 2.0);
    assert_eq!(num("offered_chunks_s"), 40.0);
    // 16 steps of 128² RGB-D: about 1.84 MB.
    assert!((1.5e6..2.5e6).contains(&num("chunk_bytes")), "{run}");
    let (sent, taken) = (num("sent"), num("taken"));
    assert!((2.0..=2.0 * 21.0).contains(&sent), "{run}");
    assert_eq!(taken, sent, "every chunk sent is taken: {run}");
    for drop in ["send_timeouts", "refused", "decode_errors", "lost"] {
        assert_eq!(run["drops"][drop], 0, "{drop}: {run}");
    }
    assert!(num("taken_chunks_s") > 0.0 && num("taken_chunks_s") <= sent, "{run}");
    assert!(num("taken_gb_s") > 0.0, "{run}");
    let (p50, p99, max) = (num("latency_ms_p50"), num("latency_ms_p99"), num("latency_ms_max"));
    assert!(p50 > 0.0 && p50 <= p99 && p99 <= max, "{run}");
    assert!(num("hellos") >= 2.0, "{run}");
    assert!(num("send_ms_p50_median") <= num("send_ms_p99_max"), "{run}");
    assert!(num("setup_secs") >= 0.0, "{run}");
}

#[test]
fn fanin_bench_tiny_mem() {
    check(&tiny("mem"), "mem");
}

#[test]
fn fanin_bench_tiny_shm() {
    check(&tiny("shm"), "shm");
}
