//! `pickfleet`: the one command-line binary. Each subcommand lives in `cmd/<name>.rs`; this file
//! only parses arguments, sets up logging, and turns errors into one line on stderr and an exit
//! code: 1, or 2 for a refused configuration, or 3 ([`EXIT_REFUSED`]) for an actor the learner
//! refused.

mod cmd;
mod common_args;
mod launch;
mod plots;

use clap::Parser;
use pickfleet_actor::process::EXIT_REFUSED;

/// mimalloc serves every allocation of the process: built with its `override` feature it
/// replaces `malloc` and `free` themselves, so libtorch's tensors come from it too (glibc's
/// malloc took 6–9 % of a learner update's profile; docs/results/throughput.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Debug, Parser)]
#[command(
    name = "pickfleet",
    version,
    about = "Reinforcement learning of suction picking in cluttered bins, at fleet scale"
)]
struct Cli {
    #[command(subcommand)]
    command: cmd::Command,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    common_args::init_logging();
    match cmd::run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // One line: the chain of causes, outermost first. Every error's own message leaves
            // its cause to the chain, so each is said once.
            eprintln!("pickfleet: error: {}", one_line(&error));
            let refused_config = error.chain().any(|c| c.is::<pickfleet_config::ConfigError>());
            let refused_actor = error
                .downcast_ref::<pickfleet_actor::process::ProcessError>()
                .is_some_and(|e| e.is_refusal());
            std::process::ExitCode::from(match (refused_config, refused_actor) {
                (true, _) => 2,
                (_, true) => EXIT_REFUSED,
                _ => 1,
            })
        }
    }
}

/// `error` and its causes, outermost first, joined by `: ` on one line.
fn one_line(error: &anyhow::Error) -> String {
    let causes: Vec<String> = error.chain().map(|c| c.to_string()).collect();
    causes.join(": ").replace('\n', " ")
}
