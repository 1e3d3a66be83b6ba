//! pickfleet's integration tests: one binary, one file per topic (ripgrep style).

mod cli_basics;
mod cods_cli;
mod crate_graph;
mod fleet_alerts;
mod fleet_faults;
mod fleet_handshake;
mod fleet_hosts;
mod fleet_netns;
mod fleet_partition;
mod fleet_prometheus;
mod fleet_resume;
mod fleet_run;
mod fleet_shm_cleanup;
mod fleet_stop;
mod fleet_support;
mod fleet_tls;
mod models;
mod pipeline;
mod proof_iceoryx2;
mod proof_metrics;
mod proof_torch;
mod proof_zenoh;
mod sim_cli;
mod train_smoke;
mod transport_conformance;
mod transport_netns;
