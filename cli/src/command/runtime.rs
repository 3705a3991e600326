//! `hcswarm runtime`: one robot's control loop, until interrupted.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use hcswarm_adapters::SimAdapter;
use hcswarm_core::Task;
use hcswarm_runtime::{Runtime, RuntimeConfig};
use hcswarm_sim::TaskConfig;
use hcswarm_transport::ZenohEndpoints;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Which robot the runtime drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AdapterKind {
    /// A robot of `hcswarm sim-node`, over Zenoh.
    Sim,
}

#[derive(Args, Debug)]
pub struct RuntimeArgs {
    /// TOML file with a full `RuntimeConfig`; the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// This robot's id.
    #[arg(long, default_value = "robot-0")]
    pub robot: String,
    /// Swarm name.
    #[arg(long, default_value = "default")]
    pub swarm: String,
    /// Task the robot works on (its encoder scales and map).
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the team (the task's size-dependent parameters).
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    /// The robot to drive.
    #[arg(long, value_enum, default_value_t = AdapterKind::Sim)]
    pub adapter: AdapterKind,
    /// Longest wait for an action, ms [default: half the control period, 50].
    #[arg(long)]
    pub action_deadline_ms: Option<u64>,
    /// Zenoh endpoints to listen on.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: Vec<String>,
    /// Zenoh's low-latency transport (every process of the swarm must use it too).
    #[arg(long)]
    pub low_latency: bool,
}

pub fn run(args: RuntimeArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str::<RuntimeConfig>(&text)
                .with_context(|| format!("parsing {}", path.display()))?
        }
        None => {
            let mut zenoh = ZenohEndpoints::new(&args.listen, &args.connect);
            zenoh.low_latency = args.low_latency;
            RuntimeConfig::new(
                &args.swarm,
                &args.robot,
                TaskConfig::new(args.task, args.agents),
                zenoh,
            )
        }
    };
    if args.config.is_some() {
        config.robot = args.robot.clone();
    }
    if let Some(ms) = args.action_deadline_ms {
        if ms == 0 {
            bail!("--action-deadline-ms must be at least 1");
        }
        config.action_deadline = Duration::from_millis(ms);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc_stop(flag);
    let mut runtime = Runtime::connect(config).context("connecting the runtime")?;
    let mut robot = match args.adapter {
        AdapterKind::Sim => SimAdapter::new(runtime.session(), &args.swarm, &args.robot)
            .context("connecting to the simulator node")?,
    };
    let report = runtime.run(&mut robot, &stop).context("running")?;
    println!(
        "{}: {} ticks, {} stopped, {} filter interventions, {} late actions, {} dropped",
        args.robot,
        report.ticks,
        report.stopped_ticks,
        report.interventions,
        report.late_actions,
        report.dropped
    );
    Ok(())
}

/// Sets `stop` on Ctrl-C, so the loop stops the wheels before the process ends.
fn ctrlc_stop(stop: Arc<AtomicBool>) {
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("a signal runtime");
        rt.block_on(async {
            let _ = tokio::signal::ctrl_c().await;
        });
        stop.store(true, Ordering::Relaxed);
    });
}
