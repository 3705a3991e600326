//! `hcswarm runtime`: one robot's control loop, or many robots' loops over one Zenoh session
//! (`--robots`), until interrupted.

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use hcswarm_adapters::epuck::{EpuckAdapter, EpuckConfig};
use hcswarm_adapters::mocap::BodyMap;
use hcswarm_adapters::{RobotAdapter, SimAdapter};
use hcswarm_core::{Point, TargetPercept, Task};
use hcswarm_runtime::{RuntimeConfig, Stage};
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
    #[arg(long, default_value = "robot-0", conflicts_with = "robots")]
    pub robot: String,
    /// Drive many robots from this process, one control loop each (its own filter,
    /// deadlines, fail-safe and status) over one Zenoh session: ids comma-separated,
    /// `PREFIX<A>..<B>` for a range, both ends included (`robot-0..99`) [default: --robot].
    #[arg(long)]
    pub robots: Option<String>,
    /// Task the robot works on (its encoder scales and map).
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the whole team (the task's size-dependent parameters, the arena's size
    /// among them) [default: 3, or the number of --robots when more].
    #[arg(long)]
    pub agents: Option<usize>,
    /// The robot to drive.
    #[arg(long, value_enum, default_value_t = AdapterKind::Sim)]
    pub adapter: AdapterKind,
    /// E-puck2: the robot's address; with --robots, one per robot, comma-separated, in
    /// their order (one Wi-Fi link each).
    #[arg(long, default_value = "127.0.0.1:1000", value_delimiter = ',')]
    pub epuck_address: Vec<String>,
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
    let robots = match &args.robots {
        Some(spec) => {
            hcswarm_runtime::parse_robot_ids(spec).map_err(|e| anyhow::anyhow!("--robots: {e}"))?
        }
        None => vec![args.robot.clone()],
    };
    let agents = args.agents.unwrap_or(robots.len().max(3));
    if robots.len() > agents {
        bail!(
            "{} robots in this process but --agents {agents} in the team",
            robots.len()
        );
    }
    let mut base = match &args.config {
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
                &robots[0],
                TaskConfig::new(args.task, agents),
                zenoh,
            )
        }
    };
    if args.metrics_addr.is_some() {
        if robots.len() > 1 {
            bail!(
                "--metrics-addr serves one robot's metrics: with --robots, read each robot's status \
                 (`hcswarm view`, `hcswarm record`) or run one runtime per robot"
            );
        }
        base.metrics_addr = args.metrics_addr;
    }
    if let Some(ms) = args.action_deadline_ms {
        if ms == 0 {
            bail!("--action-deadline-ms must be at least 1");
        }
        base.action_deadline = Duration::from_millis(ms);
    }
    let addresses: Vec<String> = match args.adapter {
        AdapterKind::Epuck if args.epuck_address.len() != robots.len() => bail!(
            "{} robots but {} --epuck-address: one address per robot, in their order",
            robots.len(),
            args.epuck_address.len()
        ),
        _ => args.epuck_address.clone(),
    };
    if args.adapter == AdapterKind::Epuck && args.task == Task::Navigation && args.target.is_none()
    {
        bail!("--adapter epuck on navigation needs --target X,Y,RADIUS");
    }
    let configs: Vec<RuntimeConfig> = robots
        .iter()
        .map(|robot| RuntimeConfig {
            robot: robot.clone(),
            ..base.clone()
        })
        .collect();
    let stop = super::stop_on_signals();
    let session = hcswarm_transport::open_session(&base.zenoh)
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let swarm = base.swarm.clone();
    let adapter =
        |runtime: &hcswarm_runtime::Runtime| -> std::result::Result<Box<dyn RobotAdapter>, String> {
            let (session, config) = (runtime.session(), runtime.config());
            match args.adapter {
                AdapterKind::Sim => Ok(Box::new(
                    SimAdapter::with_express(session, &swarm, &config.robot, config.express)
                        .map_err(|e| format!("connecting to the simulator node: {e}"))?,
                )),
                AdapterKind::Epuck => {
                    let index = robots.iter().position(|r| *r == config.robot).unwrap_or(0);
                    let mut epuck = EpuckConfig::new(&addresses[index]);
                    epuck.bodies = BodyMap(args.bodies.iter().cloned().collect());
                    epuck.target = args.target;
                    epuck.team = args.team.clone();
                    Ok(Box::new(
                        EpuckAdapter::new(session, &swarm, &config.robot, &config.task, &epuck)
                            .map_err(|e| format!("starting the e-puck adapter: {e}"))?,
                    ))
                }
            }
        };
    let outcomes = hcswarm_runtime::run_fleet(&session, configs, adapter, &stop);
    let mut failed = 0;
    for outcome in &outcomes {
        match &outcome.result {
            Ok(report) => {
                // The policy's round trip and the whole loop, p50 / p99.
                let stages = outcome.latencies.as_ref().map_or(String::new(), |l| {
                    [Stage::Policy, Stage::Total]
                        .iter()
                        .map(|&stage| {
                            let h = l.histogram(stage);
                            format!(
                                ", {} p50 {:.2} ms p99 {:.2} ms",
                                stage.name(),
                                h.value_at_quantile(0.5) as f64 / 1000.0,
                                h.value_at_quantile(0.99) as f64 / 1000.0
                            )
                        })
                        .collect()
                });
                println!(
                    "{}: {} ticks, {} stopped, {} held without sensing, {} filter interventions, {} late actions, {} dropped{stages}",
                    outcome.robot,
                    report.ticks,
                    report.stopped_ticks,
                    report.sense_failures,
                    report.interventions,
                    report.late_actions,
                    report.dropped
                )
            }
            Err(e) => {
                failed += 1;
                eprintln!("{}: {e}", outcome.robot);
            }
        }
    }
    if failed > 0 {
        bail!("{failed} of {} robots could not run", outcomes.len());
    }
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
