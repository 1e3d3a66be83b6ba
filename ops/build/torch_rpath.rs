//! Build script shared by every crate whose binaries or tests link libtorch.
//!
//! `torch-sys` (a direct dependency of each such crate, `links = "tch"`) exports the folder of
//! the libtorch it linked as `DEP_TCH_LIBTORCH_LIB`. We give the crate's binaries, tests and
//! benches an rpath to it, so they run with no `LD_LIBRARY_PATH`. `libtorch_cuda` is not linked
//! (`--as-needed` drops it, tch-rs issue 980): it would add ~270 MB to every actor. The learner
//! loads it at run time through this rpath (`pickfleet_nets::device`).

fn main() {
    // Only the libtorch location matters. (A `rerun-if-changed` naming a file that does not
    // exist — this script lives outside most crates that use it — made cargo rerun it, and
    // relink every torch crate, on every build.) Cargo rebuilds the script when it changes.
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        println!("cargo:warning=DEP_TCH_LIBTORCH_LIB unset: binaries will need LD_LIBRARY_PATH");
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
}
