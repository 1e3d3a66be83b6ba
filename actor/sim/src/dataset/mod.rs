//! The CODs multi-view dataset: the writer that renders static scenes of the simulator from
//! random camera poses into the on-disk [`format`] (the `pickfleet-dataset` crate, which CODs
//! training reads without the simulator).

pub use pickfleet_dataset as format;
pub mod writer;

pub use writer::{DatasetError, DatasetPlan, WriteProgress, WriteSummary, write_dataset};
