//! The `pickfleet` binary as a user meets it: it runs without LD_LIBRARY_PATH, links the CUDA
//! part of libtorch, and refuses bad configuration with one line naming the key.

use pickfleet_tests::{pickfleet, pickfleet_bin};
use std::process::Command;

#[test]
fn help_runs_without_ld_library_path() {
    let out = pickfleet(&["--help"]);
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("Usage: pickfleet"));
}

#[test]
fn binary_resolves_every_library_and_leaves_libtorch_cuda_to_run_time() {
    let out = Command::new("ldd")
        .arg(pickfleet_bin())
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("run ldd");
    let listing = String::from_utf8_lossy(&out.stdout);
    assert!(listing.contains("libtorch_cpu.so"), "{listing}");
    assert!(!listing.contains("not found"), "unresolved libraries:\n{listing}");
    // Linked, libtorch_cuda and the CUDA libraries would add ~270 MB to every actor; the
    // learner loads it at run time (pickfleet_nets::device, tested there).
    assert!(!listing.contains("libtorch_cuda.so"), "libtorch_cuda.so is linked:\n{listing}");
}

#[test]
fn bad_key_from_set_is_one_line_naming_the_key() {
    let out = pickfleet(&["config", "--set", "sim.num_objetcs=3"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains("unknown config key `sim.num_objetcs`"), "{stderr}");
}

#[test]
fn bad_value_in_a_file_is_one_line_naming_key_and_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("bad.toml");
    std::fs::write(&file, "[sim.camera]\nresolution = \"big\"\n").expect("write");
    let out = pickfleet(&["config", "--config", file.to_str().expect("utf-8 path")]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains("`sim.camera.resolution`") && stderr.contains("bad.toml"), "{stderr}");
}

#[test]
fn config_prints_the_effective_configuration() {
    let out = pickfleet(&["config", "--config", "config/smoke.toml", "--set", "seed=11", "--json"]);
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().expect("a JSON line");
    let json: serde_json::Value = serde_json::from_str(last).expect("valid JSON");
    assert_eq!(json["seed"], 11);
    assert_eq!(json["sim"]["num_objects"], 3);
}

/// The error line of a failed run: one line, exit code `code`, and each of `once` in it exactly
/// once (a cause is not repeated by the error that wraps it).
fn error_line(args: &[&str], code: i32, once: &[&str]) -> String {
    let out = pickfleet(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let line = stderr
        .lines()
        .find(|l| l.starts_with("pickfleet: error: "))
        .unwrap_or_else(|| panic!("no error line in {stderr}"))
        .to_string();
    assert_eq!(out.status.code(), Some(code), "{stderr}");
    for text in once {
        assert_eq!(line.matches(text).count(), 1, "{text:?} not exactly once in: {line}");
    }
    line
}

#[test]
fn a_missing_file_or_a_bad_checkpoint_prints_each_cause_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("missing.toml");
    let missing = missing.to_str().expect("utf-8 path");
    error_line(&["config", "--config", missing], 2, &[missing, "No such file or directory"]);

    // An actor whose CODs file is missing: actor → policy → CODs stream → weights file → OS.
    let cods = dir.path().join("no-cods.safetensors");
    let cods = cods.to_str().expect("utf-8 path");
    let set = format!("policy.cods_weights='{cods}'");
    let line = error_line(
        &[
            "actor",
            "--id",
            "0",
            "--config",
            "config/smoke.toml",
            "--set",
            "transport.backend=\"shm\"",
            "--set",
            &set,
        ],
        1,
        &[cods, "No such file or directory", "CODs stream"],
    );
    assert!(line.contains("policy: "), "{line}");

    // A checkpoint whose manifest is not JSON.
    let ckpt = dir.path().join("ckpt-00000001");
    std::fs::create_dir(&ckpt).expect("mkdir");
    std::fs::write(ckpt.join("MANIFEST.json"), "not json").expect("write");
    let ckpt = ckpt.to_str().expect("utf-8 path");
    error_line(
        &["eval", "--policy", ckpt, "--config", "config/smoke.toml", "--episodes", "1"],
        1,
        &[ckpt, "MANIFEST.json", "expected"],
    );
}

#[test]
fn fleet_processes_refuse_the_in_process_transport_naming_the_key() {
    use pickfleet_tests::{ChildGuard, pickfleet_command};
    use std::process::Stdio;
    // config/smoke.toml sets transport.backend = "mem": a process of its own on it could never
    // reach a peer, so each refuses at once instead of waiting forever.
    for args in [&["learner"][..], &["actor", "--id", "0"], &["evaluator", "--id", "0"]] {
        let mut command = pickfleet_command(args);
        command
            .args(["--config", "config/smoke.toml"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = ChildGuard::spawn(&mut command).expect("start pickfleet");
        let status = child.wait_timeout(std::time::Duration::from_secs(60));
        let mut stderr = String::new();
        use std::io::Read;
        child.0.stderr.take().expect("piped").read_to_string(&mut stderr).expect("read stderr");
        assert_eq!(status.and_then(|s| s.code()), Some(2), "{args:?}: {status:?}, {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: one line: {stderr}");
        assert!(
            stderr.contains("`transport.backend`") && stderr.contains("in-process only"),
            "{args:?}: {stderr}"
        );
    }
}
