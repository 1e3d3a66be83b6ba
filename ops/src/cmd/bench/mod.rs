//! `pickfleet bench`: [`transport`] (one backend's trajectory throughput, latency and weights
//! broadcast), [`fleet`] (a real fleet per actor count), [`actor`] (one actor with K
//! environments), [`fanin`] (many synthetic actors, [`fanin_actor`], against one learner that
//! only receives) and [`train`] (`pickfleet train --bench`: inference and learner throughput at
//! the configured sizes). What they share — the backend choice, clocks, percentiles, a free
//! endpoint, the load average — is in [`common`].

mod actor;
mod common;
mod fanin;
mod fanin_actor;
#[cfg(test)]
mod fanin_tests;
mod fleet;
pub(super) mod train;
mod transport;

use anyhow::Result;
use clap::{Args, Subcommand};

#[derive(Debug, Args)]
pub struct BenchCmd {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Debug, Subcommand)]
enum BenchWhat {
    /// Trajectory throughput/latency and weights broadcast of one transport backend.
    Transport(transport::TransportArgs),
    /// A real fleet per actor count: env steps/s, transport share of step time, memory.
    Fleet(fleet::FleetBenchArgs),
    /// One actor's env steps/s with K environments per actor (batched inference).
    Actor(actor::ActorBenchArgs),
    /// Many synthetic actors against one learner that only receives: chunks/s taken, latency,
    /// drops (see docs/results/scaling.md).
    Fanin(fanin::FaninArgs),
    /// One synthetic actor of `bench fanin` (started by it).
    #[command(hide = true)]
    FaninActor(fanin_actor::FaninActorArgs),
}

impl BenchCmd {
    pub fn run(self) -> Result<()> {
        match self.what {
            BenchWhat::Transport(args) => args.run(),
            BenchWhat::Fleet(args) => args.run(),
            BenchWhat::Actor(args) => args.run(),
            BenchWhat::Fanin(args) => args.run(),
            BenchWhat::FaninActor(args) => args.run(),
        }
    }
}
