//! pickfleet-sim: the cluttered-bin simulator. It never depends on torch, so it builds and tests
//! on its own.

pub mod config;

pub use config::SimConfig;
