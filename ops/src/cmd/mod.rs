//! The subcommands. Only those that really work are listed; each lives in its own file.

mod bench;
mod certs;
mod check;
mod cods;
mod config;
mod dataset;
mod eval;
mod pipeline;
mod plot;
mod processes;
mod progress;
mod replay;
mod sim;
mod train;

use anyhow::Result;
use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the effective configuration (defaults, file, then --set overrides) as TOML.
    Config(config::ConfigCmd),
    /// The simulator: `sim render` writes PNGs of a dropped scene, `sim bench` times the env.
    Sim(sim::SimCmd),
    /// Evaluate a policy (random, heuristic) on a split: completion, avg_picked, success_rate.
    Eval(eval::EvalCmd),
    /// One episode step by step, as eval plays it: `--out F.gif` (a labelled frame per action).
    Replay(replay::ReplayCmd),
    /// Write the CODs multi-view dataset (exact correspondences) for `cods train`/`cods eval`.
    Dataset(dataset::DatasetCmd),
    /// CODs descriptors: `cods train`, `cods eval` (matching error, accuracy), `cods bench`.
    Cods(cods::CodsCmd),
    /// Train the picking policy: learner + actor threads in one process (mem transport).
    Train(train::TrainCmd),
    /// Start and supervise a fleet: the learner and N actor processes (shm or zenoh).
    Launch(processes::LaunchCmd),
    /// The learner process of a fleet (`launch` starts it; run by hand across machines).
    Learner(processes::LearnerCmd),
    /// One actor process of a fleet (`launch` starts them; run by hand across machines).
    Actor(processes::ActorCmd),
    /// The fleet's evaluator: the paper's metrics of the newest weights on eval.cells (`launch`
    /// starts fleet.evaluators of them, at a lower CPU priority).
    Evaluator(processes::EvaluatorCmd),
    /// The whole job, resumable: dataset → CODs training → CODs eval → fleet training → eval
    /// table, in runs/NAME/ (with policy.cods_weights set, straight to fleet training).
    Pipeline(pipeline::PipelineCmd),
    /// The fleet's TLS certificates: `certs init` (a private CA), `certs issue NAME --host H`,
    /// `certs router-config` (a zenohd config with TLS and the fleet's access control).
    Certs(certs::CertsCmd),
    /// Learning curves of several runs in one picture: `plot --run NAME=DIR --run … --out F.png`.
    Plot(plot::PlotCmd),
    /// Self-checks of this machine: `check kernels` runs every policy variant's gradients (in
    /// both memory layouts), a learner update and an inference, and fails on a wrong kernel.
    Check(check::CheckCmd),
    /// Benchmarks: `bench transport --transport shm|zenoh` (trajectories, weights broadcast),
    /// `bench fleet --actors 1,2,4` (a real fleet: env steps/s, transport share, memory).
    Bench(bench::BenchCmd),
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Config(cmd) => cmd.run(),
        Command::Sim(cmd) => cmd.run(),
        Command::Eval(cmd) => cmd.run(),
        Command::Replay(cmd) => cmd.run(),
        Command::Dataset(cmd) => cmd.run(),
        Command::Cods(cmd) => cmd.run(),
        Command::Train(cmd) => cmd.run(),
        Command::Launch(cmd) => cmd.run(),
        Command::Learner(cmd) => cmd.run(),
        Command::Actor(cmd) => cmd.run(),
        Command::Evaluator(cmd) => cmd.run(),
        Command::Pipeline(cmd) => cmd.run(),
        Command::Certs(cmd) => cmd.run(),
        Command::Plot(cmd) => cmd.run(),
        Command::Bench(cmd) => cmd.run(),
        Command::Check(cmd) => cmd.run(),
    }
}
