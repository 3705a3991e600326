//! `hcswarm`: the one entry point. Parses arguments and calls into the libraries.

mod command;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Multi-robot reinforcement learning from training to the floor.
#[derive(Parser)]
#[command(name = "hcswarm", version, propagate_version = true)]
struct Cli {
    /// Log filter in `tracing` syntax (also read from RUST_LOG): by default hcswarm's own
    /// progress, and only warnings and errors of its dependencies (Zenoh, tract, burn).
    #[arg(long, global = true, default_value = "warn,hcswarm=info")]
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
    /// Emulate E-puck2 robots: the firmware's Wi-Fi protocol over the simulator's dynamics,
    /// with motion-capture poses on Zenoh.
    EpuckEmulator(command::epuck_emulator::EpuckEmulatorArgs),
    /// Run one robot's control loop: sense, policy over Zenoh, safety filter, wheels.
    Runtime(command::runtime::RuntimeArgs),
    /// Serve a swarm's robots with the active bundle over Zenoh, with the admin API.
    PolicyServer(command::policy_server::PolicyServerArgs),
    /// Record every message of a swarm into an MCAP file, byte for byte.
    Record(command::record::RecordArgs),
    /// Publish an MCAP recording back over Zenoh with its timing, or list its channels.
    Replay(command::record::ReplayArgs),
    /// Watch a swarm live in the browser, and swap its model from the same page.
    View(command::view::ViewArgs),
    /// Write a swarm's test certificate authority, a certificate per process and the
    /// access-control list, for a locked-down Zenoh (mutual TLS + ACL).
    ZenohPki(command::zenoh_pki::ZenohPkiArgs),
    /// Run a Zenoh router: the meeting point of a swarm spread over hosts or networks.
    ZenohRouter(command::zenoh_router::ZenohRouterArgs),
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
    /// Run the MAPPO / HAPPO / HC-MARL comparison: train the missing runs, evaluate and
    /// archive them, redraw the curves and the results table.
    Experiment(command::experiment::ExperimentArgs),
}

/// mimalloc instead of the system allocator: every PPO minibatch allocates and frees tensors of
/// megabytes, which glibc's malloc hands back to the kernel and faults in again (18x the page
/// faults); MAPPO trains about 1.14x faster end to end with mimalloc (docs/results/REPORT.md,
/// "Trainer").
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let mut filter = std::env::var("RUST_LOG").unwrap_or_else(|_| cli.log.clone());
    // Zenoh warns on every TLS connection that it skips the server-name check, which hcswarm
    // turns off on purpose (identities are certificate names, docs/runtime.md); unless asked.
    if !filter.contains("zenoh_link_tls") {
        filter.push_str(",zenoh_link_tls::utils=error");
    }
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Demo(args) => command::demo::run(args),
        Command::Sim(args) => command::sim::run(args),
        Command::SimNode(args) => command::sim_node::run(args),
        Command::EpuckEmulator(args) => command::epuck_emulator::run(args),
        Command::Runtime(args) => command::runtime::run(args),
        Command::PolicyServer(args) => command::policy_server::run(args),
        Command::Models(args) => command::models::run(args),
        Command::View(args) => command::view::run(args),
        Command::ZenohPki(args) => command::zenoh_pki::run(args),
        Command::ZenohRouter(args) => command::zenoh_router::run(args),
        Command::Record(args) => command::record::run_record(args),
        Command::Replay(args) => command::record::run_replay(args),
        Command::Train(args) => command::train::run_train(args),
        Command::Eval(args) => command::train::run_eval(args),
        Command::Export(args) => command::train::run_export(args),
        Command::Plot(args) => command::train::run_plot(args),
        Command::Experiment(args) => command::experiment::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;
    use std::path::Path;

    fn compose(file: &str) -> serde_yaml::Value {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../docker")
            .join(file);
        let mut value: serde_yaml::Value =
            serde_yaml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        value.apply_merge().unwrap();
        value
    }

    /// Every `command` of every service of a compose file laid over `compose.yaml`, by
    /// service name.
    fn commands(file: &str) -> Vec<(String, Vec<String>)> {
        let base = compose("compose.yaml");
        let compose = compose(file);
        let services = compose["services"].as_mapping().unwrap();
        services
            .iter()
            .filter_map(|(name, service)| {
                let command = service.get("command")?.as_sequence()?;
                let mut words: Vec<String> = command
                    .iter()
                    .map(|w| w.as_str().unwrap().to_owned())
                    .collect();
                // What clap would read from the environment the file sets.
                // Compose merges an overlay's environment into the base file's.
                let mut environment = base["services"][name]["environment"].clone();
                if let Some(overlay) = service.get("environment").and_then(|e| e.as_mapping()) {
                    if environment.as_mapping().is_none() {
                        environment = serde_yaml::Value::Mapping(Default::default());
                    }
                    let merged = environment.as_mapping_mut().unwrap();
                    for (k, v) in overlay {
                        merged.insert(k.clone(), v.clone());
                    }
                }
                if environment.get("HCSWARM_TOKEN").is_some() {
                    words.push("--token=from-the-environment".into());
                }
                for (var, flag) in [
                    ("HCSWARM_ZENOH_TLS_DIR", "--zenoh-tls-dir"),
                    ("HCSWARM_ZENOH_IDENTITY", "--zenoh-identity"),
                    ("HCSWARM_ZENOH_ACL", "--zenoh-acl"),
                ] {
                    if let Some(value) = environment.get(var) {
                        words.push(format!("{flag}={}", value.as_str().unwrap()));
                    }
                }
                Some((name.as_str().unwrap().to_owned(), words))
            })
            .collect()
    }

    #[test]
    fn every_compose_command_parses_with_the_cli_and_the_swarm_adds_up() {
        for file in ["compose.yaml", "compose.router.yaml"] {
            let mut robots = BTreeSet::new();
            let mut agents = BTreeSet::new();
            let mut hcswarm_services = 0;
            for (service, words) in commands(file) {
                if service == "router" {
                    continue;
                }
                hcswarm_services += 1;
                let argv = std::iter::once("hcswarm".to_owned()).chain(words);
                let cli = Cli::try_parse_from(argv)
                    .unwrap_or_else(|e| panic!("{file}, service {service}: {e}"));
                // A service on tls/ endpoints has its own certificate and the ACL; one on
                // tcp/ has neither.
                let (endpoints, identity) = match &cli.command {
                    Command::Runtime(args) => (args.zenoh.endpoints(), args.robot.clone()),
                    Command::SimNode(args) => (args.zenoh.endpoints(), "sim-node".to_owned()),
                    Command::PolicyServer(args) => {
                        let mut z =
                            hcswarm_transport::ZenohEndpoints::new(&args.listen, &args.connect);
                        z.security = args.security.security();
                        (z, "policy-server".to_owned())
                    }
                    _ => panic!("{file}: unexpected service {service}"),
                };
                let tls = endpoints
                    .connect
                    .iter()
                    .chain(&endpoints.listen)
                    .map(|e| e.starts_with("tls/"));
                let tls: BTreeSet<bool> = tls.collect();
                assert_eq!(
                    tls.len(),
                    1,
                    "{file}, {service}: tls/ and tcp/ endpoints mixed"
                );
                if tls.contains(&true) {
                    let security = &endpoints.security;
                    let cert = security
                        .tls
                        .as_ref()
                        .unwrap_or_else(|| panic!("{file}, {service}: tls/ without a certificate"));
                    assert_eq!(
                        cert.certificate,
                        Path::new("/etc/hcswarm/pki").join(format!("{identity}.pem")),
                        "{file}, {service}"
                    );
                    assert!(
                        security.access_control.is_some(),
                        "{file}, {service}: no ACL"
                    );
                } else {
                    assert_eq!(endpoints.security.tls, None, "{file}, {service}");
                }
                match cli.command {
                    Command::Runtime(args) => {
                        assert!(robots.insert(args.robot.clone()), "{file}: robot twice");
                        agents.insert(args.agents.unwrap_or(3));
                        assert_eq!(args.zenoh.swarm, "lab");
                    }
                    Command::SimNode(args) => {
                        agents.insert(args.agents);
                        assert!(
                            args.real_time,
                            "{file}: a containerised node runs in real time"
                        );
                    }
                    Command::PolicyServer(args) => {
                        let bundle = args.bundle.unwrap();
                        let local = Path::new(env!("CARGO_MANIFEST_DIR"))
                            .join("..")
                            .join(bundle.strip_prefix("/opt/hcswarm").unwrap());
                        assert!(local.join("manifest.json").is_file(), "{file}: {bundle:?}");
                    }
                    _ => panic!("{file}: unexpected service {service}"),
                }
            }
            assert_eq!(hcswarm_services, 5, "{file}");
            assert_eq!(agents.len(), 1, "{file}: one team size");
            assert_eq!(
                robots.len(),
                *agents.first().unwrap(),
                "{file}: a runtime per robot"
            );
        }
    }

    #[test]
    fn the_experiment_defaults_are_the_whole_comparison() {
        let Command::Experiment(args) = Cli::parse_from(["hcswarm", "experiment"]).command else {
            panic!("not the experiment");
        };
        assert_eq!(args.seeds, vec![1, 2, 3]);
        assert_eq!(
            args.algos,
            vec![
                hcswarm_train::Algorithm::Mappo,
                hcswarm_train::Algorithm::Happo,
                hcswarm_train::Algorithm::Hcmarl
            ]
        );
        let settings: Vec<String> = args.settings.iter().map(|s| s.to_string()).collect();
        assert_eq!(
            settings,
            [
                "rendezvous-3",
                "rendezvous-5",
                "navigation-3",
                "predator-prey-3"
            ]
        );
        assert_eq!(args.settings[2].steps, 20_000_000);
    }
}
