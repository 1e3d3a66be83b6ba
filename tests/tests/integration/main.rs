//! pickfleet's integration tests: one binary, one file per topic.

mod transport_conformance;
