//! `a1leg`: command-line tools around the A1 leg daemon (wire codec, model, experiments,
//! identification, status, config check, plots).

use a1leg::cli;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "a1leg",
    version,
    about = "Tools for the Unitree A1 leg controller"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Decode or encode low-level datagrams (A1, Go1).
    #[command(subcommand)]
    Wire(cli::wire::Command),
    /// Evaluate the leg model (dynamics, regressors) or print its parameters.
    #[command(subcommand)]
    Model(cli::model::Command),
    /// Run the offline closed-loop experiment of the paper and write metrics and plots.
    Experiment(cli::experiment::Args),
    /// Identify base parameters and friction from a recorded run.
    Identify(cli::identify::Args),
    /// Print the daemon's status (JSON), or send it a command.
    Status(cli::status::Args),
    /// E-stop now, over the daemon's e-stop socket (any number of other clients cannot delay it).
    Estop(cli::estop::Args),
    /// Validate a daemon configuration file without running it.
    CheckConfig(cli::check_config::Args),
    /// Draw tracking and estimate plots from a recording.
    Plot(cli::plot::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Wire(c) => cli::wire::run(c),
        Command::Model(c) => cli::model::run(c),
        Command::Experiment(a) => cli::experiment::run(a),
        Command::Identify(a) => cli::identify::run(a),
        Command::Status(a) => cli::status::run(a),
        Command::Estop(a) => cli::estop::run(a),
        Command::CheckConfig(a) => cli::check_config::run(a),
        Command::Plot(a) => cli::plot::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
