//! The CODs multi-view dataset: its on-disk [`format`] and the writer that renders static
//! scenes of the simulator from random camera poses into it.

pub mod format;
pub mod writer;

pub use writer::{DatasetError, DatasetPlan, WriteProgress, WriteSummary, write_dataset};
