//! The rpath to libtorch for this crate's binaries and tests (`pickfleet-torch-rpath`).

fn main() {
    pickfleet_torch_rpath::emit();
}
