//! pickfleet-torch-rpath: build support shared by every crate whose binaries or tests link
//! libtorch. Each such crate has `pickfleet-torch-rpath` as a build dependency and a `build.rs`
//! that calls [`emit`] (`tests/tests/integration/crate_graph.rs` checks both).
//!
//! `torch-sys` (a direct dependency of each such crate, `links = "tch"`) exports the folder of
//! the libtorch it linked as `DEP_TCH_LIBTORCH_LIB`. [`emit`] gives the crate's binaries, tests
//! and benches an rpath to it, so they run with no `LD_LIBRARY_PATH`. `libtorch_cuda` is not
//! linked (`--as-needed` drops it, tch-rs issue 980): it would add ~270 MB to every actor. The
//! learner loads it at run time through this rpath (`pickfleet_nets::device`).

/// Prints the cargo instructions of a torch crate's build script: the rpath to the libtorch
/// `torch-sys` linked, rerun only when that location changes. Call it from `build.rs`.
pub fn emit() {
    // Only the libtorch location matters: cargo rebuilds the script when it changes.
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        println!("cargo:warning=DEP_TCH_LIBTORCH_LIB unset: binaries will need LD_LIBRARY_PATH");
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
}
