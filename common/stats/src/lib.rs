//! pickfleet-stats: the small statistics the evaluations and benchmarks report ([`median`], the
//! Wilson and bootstrap 95 % intervals) and [`SplitMix64`], the one seed mixer and random stream
//! every crate derives its seeds and draws from. No dependencies, so every crate may use it.

mod splitmix;
mod summary;

pub use splitmix::{GOLDEN_GAMMA, SplitMix64, mix64, splitmix};
pub use summary::{bootstrap_mean_95, median, wilson_95};
