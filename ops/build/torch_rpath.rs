//! Build script shared by every crate whose binaries or tests link libtorch.
//!
//! `torch-sys` (a direct dependency of each such crate, `links = "tch"`) exports the folder of
//! the libtorch it linked as `DEP_TCH_LIBTORCH_LIB`. We give the crate's binaries, tests and
//! benches an rpath to it, so they run with no `LD_LIBRARY_PATH`, and link `libtorch_cuda`
//! explicitly: downstream binaries otherwise drop it through `--as-needed` (tch-rs issue 980)
//! and silently never see a GPU.

use std::path::Path;

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rerun-if-changed=build.rs");
    let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") else {
        println!("cargo:warning=DEP_TCH_LIBTORCH_LIB unset: binaries will need LD_LIBRARY_PATH");
        return;
    };
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    if Path::new(&lib).join("libtorch_cuda.so").exists() {
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-L{lib}");
        println!("cargo:rustc-link-arg=-ltorch_cuda");
        println!("cargo:rustc-link-arg=-Wl,--as-needed");
    }
}
