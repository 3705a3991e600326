//! `hcswarm runtime`: one robot's control loop, until interrupted.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use hcswarm_adapters::epuck::{EpuckAdapter, EpuckConfig};
use hcswarm_adapters::mocap::BodyMap;
use hcswarm_adapters::{RobotAdapter, SimAdapter};
use hcswarm_core::{Point, TargetPercept, Task};
use hcswarm_runtime::{Runtime, RuntimeConfig};
use hcswarm_sim::TaskConfig;
use std::path::PathBuf;
use std::time::Duration;

/// Which robot the runtime drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AdapterKind {
    /// A robot of `hcswarm sim-node`, over Zenoh.
    Sim,
    /// An E-puck2 over Wi-Fi (or `hcswarm epuck-emulator`), poses from motion capture.
    Epuck,
}

#[derive(Args, Debug)]
pub struct RuntimeArgs {
    /// TOML file with a full `RuntimeConfig`; the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// This robot's id.
    #[arg(long, default_value = "robot-0")]
    pub robot: String,
    /// Task the robot works on (its encoder scales and map).
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the team (the task's size-dependent parameters).
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    /// The robot to drive.
    #[arg(long, value_enum, default_value_t = AdapterKind::Sim)]
    pub adapter: AdapterKind,
    /// E-puck2: the robot's address.
    #[arg(long, default_value = "127.0.0.1:1000")]
    pub epuck_address: String,
    /// E-puck2: a motion-capture rigid body that is not named after its robot,
    /// `BODY=ROBOT` (repeatable; `ROBOT` may be `prey`).
    #[arg(long = "body", value_parser = parse_body)]
    pub bodies: Vec<(String, String)>,
    /// E-puck2: the team's robot ids, comma-separated; any other tracked body (but the prey)
    /// is a stranger the filter keeps clear of in full [default: robot-0 .. robot-{N-1}].
    #[arg(long, value_delimiter = ',')]
    pub team: Option<Vec<String>>,
    /// E-puck2, Navigation: the target region, `X,Y,RADIUS` in metres, arena frame.
    #[arg(long, value_parser = parse_target)]
    pub target: Option<TargetPercept>,
    /// Serve Prometheus metrics on `http://ADDR/metrics` [default: not served].
    #[arg(long)]
    pub metrics_addr: Option<std::net::SocketAddr>,
    /// Longest wait for an action, ms [default: half the control period, 50].
    #[arg(long)]
    pub action_deadline_ms: Option<u64>,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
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
            let zenoh = args.zenoh.endpoints();
            RuntimeConfig::new(
                &args.zenoh.swarm,
                &args.robot,
                TaskConfig::new(args.task, args.agents),
                zenoh,
            )
        }
    };
    if args.config.is_some() {
        config.robot = args.robot.clone();
    }
    if args.metrics_addr.is_some() {
        config.metrics_addr = args.metrics_addr;
    }
    if let Some(ms) = args.action_deadline_ms {
        if ms == 0 {
            bail!("--action-deadline-ms must be at least 1");
        }
        config.action_deadline = Duration::from_millis(ms);
    }
    let stop = super::stop_on_signals();
    let mut runtime = Runtime::connect(config).context("connecting the runtime")?;
    let mut robot: Box<dyn RobotAdapter> = match args.adapter {
        AdapterKind::Sim => Box::new(
            SimAdapter::new(runtime.session(), &args.zenoh.swarm, &args.robot)
                .context("connecting to the simulator node")?,
        ),
        AdapterKind::Epuck => {
            let mut epuck = EpuckConfig::new(&args.epuck_address);
            epuck.bodies = BodyMap(args.bodies.iter().cloned().collect());
            epuck.target = args.target;
            epuck.team = args.team.clone();
            if args.task == Task::Navigation && epuck.target.is_none() {
                bail!("--adapter epuck on navigation needs --target X,Y,RADIUS");
            }
            Box::new(
                EpuckAdapter::new(
                    runtime.session(),
                    &args.zenoh.swarm,
                    &args.robot,
                    &runtime.config().task,
                    &epuck,
                )
                .context("starting the e-puck adapter")?,
            )
        }
    };
    let report = runtime.run(robot.as_mut(), &stop).context("running")?;
    println!(
        "{}: {} ticks, {} stopped, {} held without sensing, {} filter interventions, {} late actions, {} dropped",
        args.robot,
        report.ticks,
        report.stopped_ticks,
        report.sense_failures,
        report.interventions,
        report.late_actions,
        report.dropped
    );
    Ok(())
}

fn parse_body(s: &str) -> Result<(String, String), String> {
    let (body, robot) = s
        .split_once('=')
        .ok_or_else(|| format!("expected BODY=ROBOT, got {s:?}"))?;
    Ok((body.to_owned(), robot.to_owned()))
}

fn parse_target(s: &str) -> Result<TargetPercept, String> {
    let values: Vec<f32> = s
        .split(',')
        .map(|v| v.trim().parse::<f32>().map_err(|e| format!("{v:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match values[..] {
        [x, y, radius] if radius > 0.0 && x.is_finite() && y.is_finite() => Ok(TargetPercept {
            centre: Point::new(x, y),
            radius,
        }),
        _ => Err(format!("expected X,Y,RADIUS with RADIUS > 0, got {s:?}")),
    }
}
