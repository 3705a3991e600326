//! `hcswarm`: the one entry point. Parses arguments and calls into the libraries.

mod command;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Multi-robot reinforcement learning from training to the floor.
#[derive(Parser)]
#[command(name = "hcswarm", version, propagate_version = true)]
struct Cli {
    /// Log filter in `tracing` syntax (also read from RUST_LOG).
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the demo swarm on the bundled simulator and write pictures of it.
    Demo(command::demo::DemoArgs),
    /// Run episodes of a task in the simulator and report steps to complete.
    Sim(command::sim::SimArgs),
    /// Run the simulator as a Zenoh node that robots' runtimes drive.
    SimNode(command::sim_node::SimNodeArgs),
    /// Run one robot's control loop: sense, policy over Zenoh, safety filter, wheels.
    Runtime(command::runtime::RuntimeArgs),
    /// Serve a swarm's robots with the active bundle over Zenoh, with the admin API.
    PolicyServer(command::policy_server::PolicyServerArgs),
    /// Talk to a policy server's admin API; write fixture bundles.
    Models(command::models::ModelsArgs),
    /// Train a team policy on the simulator and export it as a bundle.
    Train(command::train::TrainArgs),
    /// Evaluate a bundle or checkpoint on seeded episodes.
    Eval(command::train::EvalArgs),
    /// Export a training checkpoint as a model bundle.
    Export(command::train::ExportArgs),
    /// Plot learning curves of runs (mean and spread over seeds) as SVG.
    Plot(command::train::PlotArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| cli.log.clone());
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Demo(args) => command::demo::run(args),
        Command::Sim(args) => command::sim::run(args),
        Command::SimNode(args) => command::sim_node::run(args),
        Command::Runtime(args) => command::runtime::run(args),
        Command::PolicyServer(args) => command::policy_server::run(args),
        Command::Models(args) => command::models::run(args),
        Command::Train(args) => command::train::run_train(args),
        Command::Eval(args) => command::train::run_eval(args),
        Command::Export(args) => command::train::run_export(args),
        Command::Plot(args) => command::train::run_plot(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
