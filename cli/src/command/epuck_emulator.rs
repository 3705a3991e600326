//! `hcswarm epuck-emulator`: E-puck2 robots on TCP ports, the simulator behind them.

use anyhow::{Context, Result};
use clap::Args;
use hcswarm_core::Task;
use hcswarm_sim::TaskConfig;
use hcswarm_sim_node::{EmulatorConfig, EpuckEmulator, LinkLoss};
use std::net::IpAddr;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct EpuckEmulatorArgs {
    /// Task whose world the robots live in.
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the team.
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    /// Robot ids and motion-capture body names, comma-separated [default: robot-0, ...].
    #[arg(long, value_delimiter = ',')]
    pub robots: Option<Vec<String>>,
    /// Address the robots' firmware listens on.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: IpAddr,
    /// Port of the first robot; robot i listens on this + i (the firmware's own is 1000).
    #[arg(long, default_value_t = 1000)]
    pub first_port: u16,
    /// Seed of the episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Episodes to run (0: until interrupted).
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Robots keep their last wheel speeds when their client goes away, as the E-puck2's
    /// firmware does [default: they stop].
    #[arg(long, conflicts_with = "watchdog_ms")]
    pub keep_last_speeds: bool,
    /// Robots stop when no command arrived for this long, ms (a firmware with a command
    /// watchdog, which the stock one lacks).
    #[arg(long)]
    pub watchdog_ms: Option<u64>,
    /// Longest wait for every robot's first command, s.
    #[arg(long, default_value_t = 60)]
    pub ready_timeout_s: u64,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
}

pub fn run(args: EpuckEmulatorArgs) -> Result<()> {
    let task = TaskConfig::new(args.task, args.agents);
    let zenoh = args.zenoh.endpoints();
    let mut config = EmulatorConfig::new(&args.zenoh.swarm, task, args.first_port, zenoh);
    for addr in &mut config.listen {
        addr.set_ip(args.bind);
    }
    if let Some(robots) = args.robots {
        config.robots = robots;
    }
    config.seed = args.seed;
    config.episodes = (args.episodes > 0).then_some(args.episodes);
    config.ready_timeout = Duration::from_secs(args.ready_timeout_s);
    if args.keep_last_speeds {
        config.link_loss = LinkLoss::KeepsLastSpeeds;
    }
    if let Some(ms) = args.watchdog_ms {
        config.link_loss = LinkLoss::Watchdog(Duration::from_millis(ms));
    }
    let emulator = EpuckEmulator::start(config).context("starting the emulator")?;
    for (i, addr) in emulator.addresses().iter().enumerate() {
        println!("robot {i}: {addr}");
    }
    // SIGINT or SIGTERM: the world stops after its tick, every emulated robot with it.
    let stop = super::stop_on_signals();
    let handle = emulator.stopper();
    std::thread::spawn(move || {
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(20));
        }
        handle.stop();
    });
    let report = emulator.join().context("running the emulator")?;
    super::sim_node::print_report(&report);
    Ok(())
}
