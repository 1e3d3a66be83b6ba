//! `pickfleet`: the one command-line binary. Each subcommand lives in `cmd/<name>.rs`; this file
//! only parses arguments, sets up logging, and turns errors into one line on stderr and exit
//! code 1 (2 for a refused configuration).

mod cmd;
mod common_args;
mod launch;
mod plots;

use clap::Parser;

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
            // One line: the chain of causes, outermost first, each said once (library errors
            // often already include their source in their own message).
            let mut line = String::new();
            for cause in error.chain() {
                let text = cause.to_string();
                if !line.contains(&text) {
                    if !line.is_empty() {
                        line.push_str(": ");
                    }
                    line.push_str(&text);
                }
            }
            eprintln!("pickfleet: error: {}", line.replace('\n', " "));
            let refused_config = error.chain().any(|c| c.is::<pickfleet_config::ConfigError>());
            std::process::ExitCode::from(if refused_config { 2 } else { 1 })
        }
    }
}
