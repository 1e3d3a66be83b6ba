//! pickfleet's integration tests: one binary, one file per topic.

mod cods_cli;
mod transport_conformance;
mod transport_netns;
