//! The learner's and the actors' libtorch kernels on every x86-64 CPU class: `pickfleet check
//! kernels` (gradients of every policy variant in both memory layouts, a learner update, an
//! inference) run through the real binary — its allocator replaces the system's, so heap damage
//! shows — at the smoke, default, bench and paper widths, each in a subprocess of its own under
//! oneDNN's ISA capped at AVX2, at AVX, and uncapped. A machine whose oneDNN ignores the cap
//! fails here rather than passing on its own kernels.

use pickfleet_tests::{ChildGuard, pickfleet_command};
use std::io::Read;
use std::process::Stdio;
use std::time::Duration;

/// Longest one `check kernels` run may take (the paper's widths on two busy cores included).
const RUN_TIMEOUT: Duration = Duration::from_secs(240);

/// The ISA caps each width runs under: `None` is the CPU's own.
const CAPS: [Option<&str>; 3] = [Some("AVX2"), Some("AVX"), None];

/// `isa:` of oneDNN's verbose info line (`onednn_verbose,…,info,cpu,isa:Intel AVX2`).
fn reported_isa(stdout: &str) -> Option<String> {
    stdout
        .lines()
        .filter(|l| l.starts_with("onednn_verbose") && l.contains(",info,"))
        .find_map(|l| l.split_once("isa:").map(|(_, isa)| isa.trim().to_string()))
}

/// Whether oneDNN's `isa` name is within `cap`.
fn within_cap(isa: &str, cap: &str) -> bool {
    let wide = isa.contains("AVX-512") || isa.contains("AVX512") || isa.contains("AMX");
    match cap {
        "AVX2" => isa.contains("AVX2") && !wide,
        "AVX" => isa.contains("AVX") && !isa.contains("AVX2") && !wide,
        _ => false,
    }
}

/// Runs `pickfleet check kernels ARGS --json` under each cap and checks each run.
fn check_under_every_cap(args: &[&str]) {
    for cap in CAPS {
        let mut command = pickfleet_command(&["check", "kernels", "--json"]);
        command
            .args(args)
            .env("ONEDNN_VERBOSE", "1")
            .env_remove("DNNL_MAX_CPU_ISA")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        match cap {
            Some(cap) => command.env("ONEDNN_MAX_CPU_ISA", cap),
            None => command.env_remove("ONEDNN_MAX_CPU_ISA"),
        };
        let mut child = ChildGuard::spawn(&mut command).expect("start pickfleet check kernels");
        // Read both pipes while it runs (verbose output fills a pipe long before the end).
        let mut out = child.0.stdout.take().expect("piped");
        let mut err = child.0.stderr.take().expect("piped");
        let stdout = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = out.read_to_string(&mut s);
            s
        });
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err.read_to_string(&mut s);
            s
        });
        let status = child.wait_timeout(RUN_TIMEOUT);
        drop(child); // kills a run past its timeout, so the readers reach the end
        let (stdout, stderr) = (stdout.join().expect("stdout"), stderr.join().expect("stderr"));
        let what = format!("check kernels {args:?} under ONEDNN_MAX_CPU_ISA={cap:?}");
        let tail: String = stderr.lines().rev().take(20).collect::<Vec<_>>().join("\n");
        let status =
            status.unwrap_or_else(|| panic!("{what}: still running after {RUN_TIMEOUT:?}"));
        let isa = reported_isa(&stdout).unwrap_or_else(|| {
            panic!("{what}: oneDNN reported no ISA ({status}); stderr:\n{tail}")
        });
        eprintln!("{what}: oneDNN ISA {isa}");
        if let Some(cap) = cap {
            assert!(within_cap(&isa, cap), "{what}: the cap was ignored, oneDNN ran {isa}");
        }
        assert!(status.success(), "{what}: {status}; stderr (last lines, newest first):\n{tail}");
        let report: serde_json::Value = stdout
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str(l).ok())
            .unwrap_or_else(|| panic!("{what}: no JSON report"));
        assert_eq!(report["passed"], true, "{what}: {report}");
        let variants = report["variants"].as_array().expect("variants");
        assert_eq!(variants.len(), 6, "{what}: every variant: {report}");
        let mut strided = 0;
        for variant in variants {
            let projections = variant["projections"].as_array().expect("projections");
            for p in projections {
                let relative = p["relative_difference"].as_f64().expect("a difference");
                assert!(relative <= 1e-4, "{what}: {p}");
                strided += usize::from(p["stride"].as_i64() > Some(1));
            }
        }
        // cods_depth, depth_only, shao and direct_cods each have a strided shortcut (layer2).
        assert!(strided >= 4, "{what}: {strided} strided projections checked: {report}");
    }
}

#[test]
fn kernels_are_right_at_the_smoke_widths_on_every_isa() {
    check_under_every_cap(&["--config", "config/smoke.toml"]);
}

#[test]
fn kernels_are_right_at_the_default_widths_on_every_isa() {
    check_under_every_cap(&[]);
}

#[test]
fn kernels_are_right_at_the_bench_widths_on_every_isa() {
    check_under_every_cap(&["--config", "config/bench.toml"]);
}

#[test]
fn kernels_are_right_at_the_paper_widths_on_every_isa() {
    // Every channel count of the paper's widths, at 128² rather than 256² (a quarter of the
    // work, the same kernels by channel count): `pickfleet check kernels --config
    // config/paper.toml --batch 1` runs the full size by hand.
    check_under_every_cap(&[
        "--config",
        "config/paper.toml",
        "--batch",
        "1",
        "--set",
        "sim.camera.resolution=128",
        "--set",
        "learner.threads=2",
    ]);
}

#[test]
fn the_isa_names_of_onednn_are_read_and_compared_with_the_cap() {
    let line = "onednn_verbose,v1,info,cpu,isa:Intel AVX2\n";
    assert_eq!(reported_isa(line).as_deref(), Some("Intel AVX2"));
    assert!(within_cap("Intel AVX2", "AVX2") && within_cap("Intel AVX", "AVX"));
    assert!(!within_cap("Intel AVX-512 with AVX512BW, AVX512VL, and AVX512DQ extensions", "AVX2"));
    assert!(!within_cap("Intel AVX2", "AVX"));
    assert_eq!(reported_isa("onednn_verbose,v1,primitive,exec,cpu,convolution\n"), None);
}
