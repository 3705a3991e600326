//! `hcswarm demo`: the demo swarm on the bundled simulator.
//!
//! By default the whole stack runs, on loopback, in this process: the simulator node
//! (lock-step, or real time with `--real-time`), a policy server serving the bundled model
//! for the task, and one runtime per robot with its own safety filter, each with its own
//! Zenoh session (a team of more than 10 shares one, as `hcswarm runtime --robots` does). It prints each episode and a summary (steps to complete, collisions,
//! filter interventions, per-stage latency), writes a GIF, a trajectory SVG and a PNG of the
//! first episode, and exits non-zero with the reason when an episode was not completed.
//!
//! `--in-process` keeps the single-process run: the scripted local policy through each
//! robot's filter on every task, no Zenoh.

use super::sim::{BuiltinPolicy, TABLE_HEADER, evaluate, table_row, write_pictures};
use anyhow::{Context, Result, bail};
use clap::Args;
use hcswarm_adapters::{SimAdapter, SimNode, SimNodeConfig, StepMode, default_robot_ids};
use hcswarm_core::{
    EpisodeMsg, RobotTopic, SimStateMsg, StageLatency, StatusMsg, SwarmKeys, Task, WireMessage,
};
use hcswarm_policy_server::{DropReason, PolicyServer, ServerConfig};
use hcswarm_runtime::RuntimeConfig;
use hcswarm_sim::{Env, Frame, Recording, TaskConfig};
use hcswarm_transport::{ZenohEndpoints, free_loopback_port, open_session};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Teams up to this size get a Zenoh session per robot; larger ones share one.
const SESSION_PER_ROBOT_UP_TO: usize = 10;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Task of the swarm demo.
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the team [default: as the bundle was trained, 3].
    #[arg(long)]
    pub agents: Option<usize>,
    /// Bundle directory to serve [default: the newest bundled `mappo-TASK-3` in --models].
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Folder of the bundled models.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Episodes to run [default: 1; with --view, until interrupted].
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Step on the wall clock (10 Hz) instead of as fast as lock-step allows.
    #[arg(long)]
    pub real_time: bool,
    /// Longest wait for an action before a robot stops for the tick, ms [default: 1000 in
    /// lock-step, where nothing else waits; 50 in real time, half the control period].
    #[arg(long)]
    pub action_deadline_ms: Option<u64>,
    /// The single-process demo instead: the local policy through the filter, every task.
    #[arg(long)]
    pub in_process: bool,
    /// Robots per team of the single-process demo.
    #[arg(long, default_value_t = 5)]
    pub in_process_agents: usize,
    /// Folder for the pictures and `summary.json`.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Side of the pictures in pixels.
    #[arg(long, default_value_t = 360)]
    pub picture_size: u32,
    /// Watch it live in the browser: real time, the page served on --view-http, model
    /// control from the page (every bundled model of the task and team size is in the policy
    /// server's repository), and the page kept up until SIGINT.
    #[arg(long)]
    pub view: bool,
    /// HTTP address of the --view page.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub view_http: std::net::SocketAddr,
    /// Record every message of the run into this MCAP file (`hcswarm replay`).
    #[arg(long)]
    pub record: Option<PathBuf>,
}

pub fn run(mut args: DemoArgs) -> Result<()> {
    anyhow::ensure!(args.episodes != Some(0), "--episodes must be at least 1");
    if args.in_process {
        anyhow::ensure!(
            !args.view && args.record.is_none(),
            "--view and --record watch the swarm over Zenoh: leave out --in-process"
        );
        return run_in_process(&args);
    }
    if args.view {
        args.real_time = true;
    }
    run_stack(&args)
}

/// Every other bundled model of `task` for a team of `agents` (`NAME-TASK-AGENTS/VERSION`,
/// every version), for the view's model panel.
fn other_bundles(args: &DemoArgs, served: &Path, agents: usize) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(&args.models) else {
        return Vec::new();
    };
    let suffix = format!("-{}-{agents}", args.task);
    let mut found = Vec::new();
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name();
        if !name.to_str().is_some_and(|n| n.ends_with(&suffix)) {
            continue;
        }
        let Ok(versions) = std::fs::read_dir(entry.path()) else {
            continue;
        };
        for v in versions.filter_map(|e| e.ok()) {
            let dir = v.path();
            if dir.join("manifest.json").exists()
                && dir.canonicalize().ok() != served.canonicalize().ok()
            {
                found.push(dir);
            }
        }
    }
    found.sort();
    found
}

/// The bundle to serve for `task`: `--bundle`, or the newest version of `mappo-TASK-3`.
fn pick_bundle(args: &DemoArgs) -> Result<PathBuf> {
    if let Some(b) = &args.bundle {
        return Ok(b.clone());
    }
    let mut roots = vec![args.models.clone()];
    // Run from elsewhere than the repository: the models the binary was built with.
    roots.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models"));
    for root in roots {
        let dir = root.join(format!("mappo-{}-3", args.task));
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let newest = entries
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let v: u64 = e.file_name().to_str()?.parse().ok()?;
                e.path()
                    .join("manifest.json")
                    .exists()
                    .then_some((v, e.path()))
            })
            .max_by_key(|(v, _)| *v);
        if let Some((_, path)) = newest {
            return Ok(path);
        }
    }
    bail!(
        "no bundled model for {} in {} (pass --bundle DIR, or --in-process for the scripted demo)",
        args.task,
        args.models.display()
    )
}

/// Statuses and states the demo watches on the bus.
#[derive(Default)]
struct Watch {
    statuses: BTreeMap<String, StatusMsg>,
    /// The first episode's states.
    frames: Vec<SimStateMsg>,
    episodes: Vec<EpisodeMsg>,
}

fn run_stack(args: &DemoArgs) -> Result<()> {
    let bundle = pick_bundle(args)?;
    let manifest = hcswarm_bundle::read_bundle(&bundle)
        .with_context(|| format!("reading bundle {}", bundle.display()))?
        .manifest;
    if manifest.task != args.task {
        bail!(
            "bundle {} was trained on {}, not {}",
            bundle.display(),
            manifest.task,
            args.task
        );
    }
    let agents = args
        .agents
        .or_else(|| {
            manifest
                .hyperparameters
                .get("agents")
                .and_then(|v| v.as_u64())
                .map(|v| v as usize)
        })
        .unwrap_or(3);
    let task = TaskConfig::new(args.task, agents);
    // Refused once, here, rather than by every runtime and the node.
    task.validate()
        .with_context(|| format!("{agents} robots on {}", args.task))?;
    let swarm = "demo";
    let port = free_loopback_port().context("finding a free loopback port")?;
    let hub = format!("tcp/127.0.0.1:{port}");
    // Every session listens on a port of its own too: peers learn of each other through the
    // hub (gossip) and connect directly, as peers do not forward for one another.
    let client =
        || ZenohEndpoints::new(&["tcp/127.0.0.1:0".to_owned()], std::slice::from_ref(&hub));
    println!(
        "hcswarm demo: {agents} robots on {}, bundle {}/{} served over Zenoh on {hub}, one runtime and safety filter per robot, {}",
        args.task,
        manifest.name,
        manifest.version,
        if args.real_time {
            "real time"
        } else {
            "lock-step"
        }
    );

    // The policy server listens; everything else connects to it.
    let repository = tempfile::tempdir().context("creating the policy repository")?;
    let mut server_config = ServerConfig::new(swarm, repository.path().to_owned(), "demo");
    server_config.initial_bundle = Some(bundle.clone());
    server_config.admin_addr = "127.0.0.1:0".parse().expect("an address");
    server_config.zenoh = ZenohEndpoints::new(std::slice::from_ref(&hub), &[]);
    // Lock-step runs repeat themselves: a robot's answer must not depend on which robots
    // shared its batch (the last bit of a batched plan's arithmetic can).
    server_config.reproducible = !args.real_time;
    let tokio = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    let server = tokio
        .block_on(PolicyServer::start(server_config))
        .context("starting the policy server")?;
    let admin_url = format!("http://{}", server.admin_addr);

    // Watch statuses, states and episode ends.
    let watch = Arc::new(Mutex::new(Watch::default()));
    let observer = open_session(&client()).map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let keys = SwarmKeys::new(swarm)?;
    let w = watch.clone();
    let _statuses = observer
        .declare_subscriber(keys.all_robots(RobotTopic::Status))
        .callback(move |s| {
            if let Ok(msg) = StatusMsg::from_bytes(&s.payload().to_bytes()) {
                w.lock().unwrap().statuses.insert(msg.robot.clone(), msg);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let w = watch.clone();
    let _states = observer
        .declare_subscriber(keys.sim("state")?)
        .callback(move |s| {
            if let Ok(msg) = SimStateMsg::from_bytes(&s.payload().to_bytes())
                && msg.episode == 0
            {
                w.lock().unwrap().frames.push(msg);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let w = watch.clone();
    let _episodes = observer
        .declare_subscriber(keys.sim("episode")?)
        .callback(move |s| {
            if let Ok(msg) = EpisodeMsg::from_bytes(&s.payload().to_bytes()) {
                println!(
                    "episode {}: {} in {} steps, {} collisions, {} late ticks",
                    msg.episode,
                    if msg.success {
                        "completed"
                    } else {
                        "NOT completed"
                    },
                    msg.steps,
                    msg.collisions,
                    msg.late_ticks
                );
                w.lock().unwrap().episodes.push(msg);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;

    let recorder = match &args.record {
        Some(path) => Some(
            hcswarm_record::Recorder::start(&observer, swarm, path)
                .with_context(|| format!("recording into {}", path.display()))?,
        ),
        None => None,
    };
    let episodes = match (args.episodes, args.view) {
        (Some(n), _) => Some(n as u64),
        (None, true) => None,
        (None, false) => Some(1),
    };
    let signals = args.view.then(super::stop_on_signals);
    let view = if args.view {
        // The page can swap between every bundled model of the task.
        let http = reqwest::blocking::Client::new();
        for dir in other_bundles(args, &bundle, agents) {
            let pushed = super::models::push_request(&http, &admin_url, "demo", &dir, false)?
                .send()
                .with_context(|| format!("uploading {}", dir.display()))?;
            if !pushed.status().is_success() {
                eprintln!(
                    "the policy server refused {}: {}",
                    dir.display(),
                    pushed.text().unwrap_or_default()
                );
            }
        }
        let mut config = hcswarm_view::ViewConfig::new(swarm);
        config.http = args.view_http;
        config.admin = Some(hcswarm_view::AdminLink {
            url: admin_url.clone(),
            token: Some("demo".to_owned()),
        });
        config.scene = Some(super::view::scene_of(&task, default_robot_ids(agents))?);
        let view = tokio
            .block_on(hcswarm_view::View::start(&observer, config))
            .context("starting the view")?;
        println!("{}", view.url());
        println!(
            "the live view is at {} ({}; SIGINT to stop)",
            view.url(),
            match episodes {
                Some(n) => format!("{n} episodes, then the page stays up"),
                None => "episodes until interrupted".to_owned(),
            }
        );
        Some(view)
    } else {
        None
    };

    // One runtime per robot, each with its own session up to 10 robots (see below).
    let node_config = {
        let mut c = SimNodeConfig::new(swarm, task.clone(), client());
        c.seed = args.seed;
        c.episodes = episodes;
        c.mode = if args.real_time {
            StepMode::RealTime
        } else {
            StepMode::LockStep {
                timeout: Duration::from_secs(2),
            }
        };
        c
    };
    let stop = Arc::new(AtomicBool::new(false));
    let configs: Vec<RuntimeConfig> = node_config
        .robots
        .iter()
        .map(|robot| {
            let mut config = RuntimeConfig::new(swarm, robot, task.clone(), client());
            let default_deadline = if args.real_time { 50 } else { 1000 };
            config.action_deadline =
                Duration::from_millis(args.action_deadline_ms.unwrap_or(default_deadline));
            if !args.real_time {
                // Lock-step: percepts come when the node steps, which waits for every robot.
                config.sense_timeout = Duration::from_secs(3);
            }
            config
        })
        .collect();
    // Up to SESSION_PER_ROBOT_UP_TO robots each get a Zenoh session of their own, as one
    // process per robot has; a larger team shares one, as `hcswarm runtime --robots` does (a
    // mesh of a thousand peers would cost a connection per pair).
    let sessions: Vec<zenoh::Session> = if agents <= SESSION_PER_ROBOT_UP_TO {
        configs
            .iter()
            .map(|_| open_session(&client()))
            .collect::<Result<_, _>>()
    } else {
        open_session(&client()).map(|s| vec![s])
    }
    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let fleets: Vec<Vec<RuntimeConfig>> = if sessions.len() == 1 {
        vec![configs]
    } else {
        configs.into_iter().map(|c| vec![c]).collect()
    };
    let mut runtimes = Vec::new();
    for (session, configs) in sessions.into_iter().zip(fleets) {
        let stop = stop.clone();
        runtimes.push(std::thread::spawn(move || {
            let adapter = |session: &zenoh::Session, config: &RuntimeConfig| {
                SimAdapter::with_express(session, swarm, &config.robot, config.express)
                    .map(|a| Box::new(a) as Box<dyn hcswarm_adapters::RobotAdapter>)
                    .map_err(|e| e.to_string())
            };
            hcswarm_runtime::run_fleet(&session, configs, adapter, &stop)
        }));
    }
    let started = Instant::now();
    let node_stop = signals.clone().unwrap_or_default();
    let node = SimNode::run(node_config, &node_stop);
    let wall = started.elapsed();
    if let (Some(view), Some(signals), Some(_)) = (&view, &signals, episodes) {
        println!(
            "the episodes are done; the view stays at {} until SIGINT",
            view.url()
        );
        while !signals.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    stop.store(true, Ordering::Relaxed);
    let mut reports = Vec::new();
    for r in runtimes {
        for outcome in r.join().unwrap_or_default() {
            match outcome.result {
                Ok(report) => reports.push(report),
                Err(e) => eprintln!("{}'s runtime failed: {e}", outcome.robot),
            }
        }
    }
    // Where every robot-tick's messages went: a stopped tick is an observation the server
    // never got, one it dropped (by reason), or an answer that never came back in time.
    let messages = MessageAccount {
        observations_sent: reports.iter().map(|r| r.ticks).sum(),
        received: server.metrics().observations.get(),
        dropped: DropReason::ALL
            .iter()
            .map(|&r| (r.label(), server.metrics().dropped(r)))
            .filter(|&(_, n)| n > 0)
            .collect(),
        answered: server.metrics().actions.get(),
        late_answers: reports.iter().map(|r| r.late_actions).sum(),
    };
    tokio.block_on(server.shutdown());
    if let Some(view) = view {
        tokio.block_on(view.shutdown());
    }
    let node = node.context("running the simulator node")?;

    // Let the last statuses and states arrive.
    std::thread::sleep(Duration::from_millis(200));
    if let (Some(recorder), Some(path)) = (recorder, &args.record) {
        let summary = recorder
            .finish()
            .with_context(|| format!("closing the recording {}", path.display()))?;
        println!(
            "recorded {} messages on {} channels into {}",
            summary.messages,
            summary.channels.len(),
            path.display()
        );
    }
    let watch = watch.lock().unwrap();
    let ticks: u64 = reports.iter().map(|r| r.ticks).sum();
    let interventions: u64 = reports.iter().map(|r| r.interventions).sum();
    let stopped: u64 = reports.iter().map(|r| r.stopped_ticks).sum();
    println!();
    println!(
        "| episodes | completed | steps to complete (mean) | collisions | late ticks | robot-ticks | filter interventions | stopped robot-ticks | wall time |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let completed = node.episodes.iter().filter(|e| e.success).count();
    let mean_steps = if node.episodes.is_empty() {
        "-".to_owned()
    } else {
        let sum: f64 = node.episodes.iter().map(|e| f64::from(e.steps)).sum();
        format!("{:.1}", sum / node.episodes.len() as f64)
    };
    let collisions: u32 = node.episodes.iter().map(|e| e.collisions).sum();
    println!(
        "| {} | {completed} | {mean_steps} | {collisions} | {} | {ticks} | {interventions} | {stopped} | {:.1} s |",
        node.episodes.len(),
        node.late_ticks,
        wall.as_secs_f64()
    );
    println!();
    println!("{messages}");
    println!();
    println!("Per-stage latency, p50 / p99 / max (us), over every robot's loop:");
    for (robot, status) in &watch.statuses {
        let line: Vec<String> = status
            .latency
            .iter()
            .map(|s: &StageLatency| {
                format!(
                    "{} {:.0}/{:.0}/{:.0}",
                    s.stage, s.p50_us, s.p99_us, s.max_us
                )
            })
            .collect();
        println!("  {robot}: {}", line.join(", "));
    }

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut written = Vec::new();
    if let Some(recording) = recording_of(&task, args.seed, &watch.frames) {
        written.extend(write_pictures(
            &recording,
            &args.out,
            &format!("{}-{agents}-stack", args.task),
            args.picture_size,
        )?);
    }
    let summary = serde_json::json!({
        "task": args.task,
        "agents": agents,
        "bundle": format!("{}/{}", manifest.name, manifest.version),
        "mode": if args.real_time { "real-time" } else { "lock-step" },
        "episodes": node.episodes.iter().map(|e| serde_json::json!({
            "episode": e.episode, "steps": e.steps, "success": e.success,
            "collisions": e.collisions, "late_ticks": e.late_ticks,
        })).collect::<Vec<_>>(),
        "robot_ticks": ticks,
        "interventions": interventions,
        "stopped_robot_ticks": stopped,
        "messages": {
            "observations_sent": messages.observations_sent,
            "received_by_server": messages.received,
            "dropped_by_server": &messages.dropped,
            "answered": messages.answered,
            "late_answers": messages.late_answers,
        },
        "latency": watch.statuses.iter().map(|(r, s)| (r.clone(), s.latency.clone())).collect::<BTreeMap<_, _>>(),
        "wall_s": wall.as_secs_f64(),
    });
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)?;
    written.push(path);
    for p in written {
        println!("wrote {}", p.display());
    }
    if let Some(wanted) = episodes
        && (node.episodes.len() as u64) < wanted
    {
        bail!("only {} of {wanted} episodes ran", node.episodes.len());
    }
    if completed < node.episodes.len() {
        bail!(
            "{} of {} episodes were not completed within the episode limit",
            node.episodes.len() - completed,
            node.episodes.len()
        );
    }
    Ok(())
}

/// The run's message accounting, runtimes' and policy server's counters side by side.
struct MessageAccount {
    /// Observations the runtimes published (one per tick).
    observations_sent: u64,
    /// Observations the policy server decoded.
    received: u64,
    /// Observations the server dropped, by reason (only reasons that occurred).
    dropped: BTreeMap<&'static str, u64>,
    /// Actions the server published.
    answered: u64,
    /// Actions that reached their robot after the tick's deadline.
    late_answers: u64,
}

impl std::fmt::Display for MessageAccount {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "messages: {} observations sent, {} received by the policy server",
            self.observations_sent, self.received
        )?;
        if !self.dropped.is_empty() {
            let reasons: Vec<String> = self
                .dropped
                .iter()
                .map(|(reason, n)| format!("{n} {reason}"))
                .collect();
            write!(f, " (dropped: {})", reasons.join(", "))?;
        }
        write!(
            f,
            ", {} answered, {} answers late",
            self.answered, self.late_answers
        )
    }
}

/// The first episode as a [`Recording`], from the simulator's published states.
fn recording_of(task: &TaskConfig, seed: u64, frames: &[SimStateMsg]) -> Option<Recording> {
    let env = Env::new(task.clone(), seed).ok()?;
    let mut recording = Recording::new(&env);
    recording.target = frames.first()?.target;
    let mut collisions = 0;
    for s in frames {
        collisions += s.robot_contacts + s.obstacle_contacts;
        recording.frames.push(Frame {
            step: s.step,
            robots: s.poses.clone(),
            prey: s.prey,
            collisions,
        });
    }
    // The start, from the environment the node began with.
    recording.frames.insert(
        0,
        Frame {
            step: 0,
            robots: env.world().robots.iter().map(|r| r.pose).collect(),
            prey: env.prey().map(|p| p.position),
            collisions: 0,
        },
    );
    Some(recording)
}

fn run_in_process(args: &DemoArgs) -> Result<()> {
    let agents = args.in_process_agents;
    println!(
        "hcswarm demo --in-process: {agents} robots per team, the scripted local policy through each robot's safety filter, bundled simulator"
    );
    println!("{TABLE_HEADER}");
    let mut summary = Vec::new();
    let mut pictures = Vec::new();
    for task in Task::ALL {
        let config = TaskConfig::new(task, agents);
        let evaluation = evaluate(
            config,
            BuiltinPolicy::Local,
            true,
            args.episodes.unwrap_or(1),
            args.seed,
            true,
        )?;
        println!(
            "{}",
            table_row(
                task,
                agents,
                "local + safety",
                &evaluation.stats,
                evaluation.filter.as_ref()
            )
        );
        let stats = evaluation.stats;
        if let Some(rec) = evaluation.recording {
            pictures.extend(write_pictures(
                &rec,
                &args.out,
                &format!("{task}-{agents}"),
                args.picture_size,
            )?);
        }
        summary.push(serde_json::json!({ "task": task, "agents": agents, "policy": "local", "safety": true, "stats": stats, "filter": evaluation.filter }));
    }
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)?;
    pictures.push(path);
    for p in pictures {
        println!("wrote {}", p.display());
    }
    Ok(())
}
