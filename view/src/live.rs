//! The live picture of a swarm the page draws: robots, scene, episodes, consensus agreement,
//! folded from the swarm's messages and turned into [`Snapshot`]s.

use hcswarm_core::{
    ActionMsg, EpisodeMsg, Obstacle, PoseExt, PoseMsg, RobotMode, SceneMsg, SimStateMsg, StatusMsg,
};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Positions kept per robot for its trail (4 s at 10 Hz).
pub const TRAIL_LENGTH: usize = 40;

/// Finished episodes the page lists.
const EPISODES_KEPT: usize = 50;

/// How long a robot shows as filtered after its status reported new interventions.
const FILTER_HIGHLIGHT: Duration = Duration::from_millis(1500);

/// After this long without a status, a robot's mode shows as unknown.
const STATUS_STALE: Duration = Duration::from_secs(3);

/// One robot as the view knows it.
#[derive(Clone, Debug, Default)]
struct RobotLive {
    pose: Option<[f32; 3]>,
    trail: VecDeque<[f32; 2]>,
    status: Option<(StatusMsg, Instant)>,
    filtered_until: Option<Instant>,
    action: Option<ActionMsg>,
    late: bool,
}

impl RobotLive {
    fn set_pose(&mut self, x: f32, y: f32, theta: f32) {
        self.pose = Some([x, y, theta]);
        if self.trail.len() == TRAIL_LENGTH {
            self.trail.pop_front();
        }
        self.trail.push_back([x, y]);
    }
}

/// Where the poses come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// The simulator's ground truth.
    Simulator,
    /// A motion-capture bridge (or the E-puck2 emulator).
    Capture,
}

/// Everything the view has heard of the swarm.
#[derive(Debug, Default)]
pub struct Live {
    scene: Option<SceneMsg>,
    source: Option<PoseSource>,
    robots: BTreeMap<String, RobotLive>,
    episode: u64,
    step: u32,
    frames: u64,
    steps_total: u64,
    contacts_episode: u64,
    contacts_total: u64,
    prey: Option<[f32; 2]>,
    target: Option<[f32; 3]>,
    episodes: VecDeque<EpisodeMsg>,
    /// Messages that did not decode.
    dropped: u64,
    last_sim_state: Option<Instant>,
}

/// The scene as the page draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneView {
    pub task: String,
    pub half_extent: f32,
    pub obstacles: Vec<ObstacleView>,
    pub sensing_radius: f32,
    pub robot_radius: f32,
}

/// An obstacle as the page draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ObstacleView {
    Circle { x: f32, y: f32, r: f32 },
    Box { x: f32, y: f32, hx: f32, hy: f32 },
}

/// One robot as the page draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotView {
    pub id: String,
    /// `[x, y, heading]`, metres and radians, when a pose was heard.
    pub pose: Option<[f32; 3]>,
    pub trail: Vec<[f32; 2]>,
    /// `running`, `stopped`, or `unknown` (no status in 3 s).
    pub mode: String,
    pub reason: Option<String>,
    /// The safety filter changed this robot's command since its previous status.
    pub filtering: bool,
    pub interventions: u64,
    pub ticks: u64,
    /// The runtime's sensing-to-wheels latency, p50 and p99, ms.
    pub latency_ms: Option<[f32; 2]>,
    pub bundle: Option<String>,
    /// Consensus class per layer of the last answer (HC-MARL bundles; empty otherwise).
    pub classes: Vec<u32>,
    /// Its command for the last simulator tick was late (it held still).
    pub late: bool,
}

/// One frame of the page: the whole picture, as JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub swarm: String,
    pub source: Option<String>,
    pub scene: Option<SceneView>,
    pub episode: u64,
    pub step: u32,
    /// Simulator states received.
    pub frames: u64,
    /// Ticks stepped since the view started.
    pub steps_total: u64,
    pub contacts_episode: u64,
    pub contacts_total: u64,
    pub prey: Option<[f32; 2]>,
    /// `[x, y, radius]` of Navigation's target region.
    pub target: Option<[f32; 3]>,
    pub robots: Vec<RobotView>,
    /// Per consensus layer, the share of robots in that layer's most common class.
    pub agreement: Vec<f32>,
    /// Finished episodes, oldest first (the last 50).
    pub episodes: Vec<EpisodeView>,
    /// Whether the page may offer model control.
    pub admin: bool,
    pub dropped: u64,
}

/// A finished episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeView {
    pub episode: u64,
    pub steps: u32,
    pub success: bool,
    pub collisions: u32,
    pub late_ticks: u32,
}

fn scene_view(scene: &SceneMsg) -> SceneView {
    SceneView {
        task: scene.task.to_string(),
        half_extent: scene.half_extent,
        obstacles: scene
            .obstacles
            .iter()
            .map(|o| match *o {
                Obstacle::Circle { centre, radius } => ObstacleView::Circle {
                    x: centre.x,
                    y: centre.y,
                    r: radius,
                },
                Obstacle::Box {
                    centre,
                    half_extents,
                } => ObstacleView::Box {
                    x: centre.x,
                    y: centre.y,
                    hx: half_extents.x,
                    hy: half_extents.y,
                },
            })
            .collect(),
        sensing_radius: scene.sensing_radius,
        robot_radius: scene.robot_radius,
    }
}

impl Live {
    /// A view of nothing yet, drawing `scene` until the swarm sends one.
    pub fn new(scene: Option<SceneMsg>) -> Self {
        Self {
            scene,
            ..Self::default()
        }
    }

    fn robot(&mut self, id: &str) -> &mut RobotLive {
        if !self.robots.contains_key(id) {
            self.robots.insert(id.to_owned(), RobotLive::default());
        }
        self.robots.get_mut(id).expect("just inserted")
    }

    /// The simulator's state after a tick.
    pub fn on_sim_state(&mut self, msg: &SimStateMsg, now: Instant) {
        if msg.episode != self.episode || msg.step < self.step {
            self.contacts_episode = 0;
            for robot in self.robots.values_mut() {
                robot.trail.clear();
            }
        }
        self.source = Some(PoseSource::Simulator);
        self.last_sim_state = Some(now);
        self.episode = msg.episode;
        self.step = msg.step;
        self.frames += 1;
        self.steps_total += 1;
        let contacts = u64::from(msg.robot_contacts) + u64::from(msg.obstacle_contacts);
        self.contacts_episode += contacts;
        self.contacts_total += contacts;
        self.prey = msg.prey.map(|p| [p.x, p.y]);
        self.target = msg.target.map(|t| [t.centre.x, t.centre.y, t.radius]);
        for (id, pose) in msg.robots.iter().zip(&msg.poses) {
            let p = pose.position();
            let heading = pose.heading();
            let late = msg.late_robots.contains(id);
            let robot = self.robot(id);
            robot.set_pose(p.x, p.y, heading);
            robot.late = late;
        }
    }

    /// A pose measured by a capture bridge; ignored while the simulator's truth arrives.
    pub fn on_capture_pose(&mut self, msg: &PoseMsg, now: Instant) {
        if self
            .last_sim_state
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            return;
        }
        self.source = Some(PoseSource::Capture);
        let p = msg.pose.position();
        if msg.body == "prey" {
            self.prey = Some([p.x, p.y]);
        } else {
            let heading = msg.pose.heading();
            self.robot(&msg.body).set_pose(p.x, p.y, heading);
        }
    }

    /// The static world of the current episode.
    pub fn on_scene(&mut self, msg: SceneMsg) {
        self.target = msg.target.map(|t| [t.centre.x, t.centre.y, t.radius]);
        self.scene = Some(msg);
    }

    /// An episode's end.
    pub fn on_episode(&mut self, msg: EpisodeMsg) {
        if self.episodes.len() == EPISODES_KEPT {
            self.episodes.pop_front();
        }
        self.episodes.push_back(msg);
    }

    /// A runtime's status.
    pub fn on_status(&mut self, msg: StatusMsg, now: Instant) {
        let robot = self.robot(&msg.robot.clone());
        let before = robot.status.as_ref().map(|(s, _)| s.interventions);
        if before.is_some_and(|b| msg.interventions > b) {
            robot.filtered_until = Some(now + FILTER_HIGHLIGHT);
        }
        robot.status = Some((msg, now));
    }

    /// The policy server's answer to a robot.
    pub fn on_action(&mut self, msg: ActionMsg) {
        let id = msg.robot.clone();
        self.robot(&id).action = Some(msg);
    }

    /// A message that did not decode.
    pub fn on_dropped(&mut self) {
        self.dropped += 1;
    }

    /// The picture at `now`.
    pub fn snapshot(&self, swarm: &str, admin: bool, now: Instant) -> Snapshot {
        let robots: Vec<RobotView> = self
            .robots
            .iter()
            .map(|(id, r)| {
                let status = r
                    .status
                    .as_ref()
                    .filter(|(_, at)| now.duration_since(*at) < STATUS_STALE);
                RobotView {
                    id: id.clone(),
                    pose: r.pose,
                    trail: r.trail.iter().copied().collect(),
                    mode: match status.map(|(s, _)| s.mode) {
                        Some(RobotMode::Running) => "running",
                        Some(RobotMode::Stopped) => "stopped",
                        None => "unknown",
                    }
                    .to_owned(),
                    reason: status.and_then(|(s, _)| s.reason.clone()),
                    filtering: r.filtered_until.is_some_and(|t| now < t),
                    interventions: r.status.as_ref().map_or(0, |(s, _)| s.interventions),
                    ticks: r.status.as_ref().map_or(0, |(s, _)| s.ticks),
                    latency_ms: r.status.as_ref().and_then(|(s, _)| {
                        s.latency
                            .iter()
                            .find(|l| l.stage == "total" && l.count > 0)
                            .map(|l| [l.p50_us / 1000.0, l.p99_us / 1000.0])
                    }),
                    bundle: r
                        .action
                        .as_ref()
                        .map(|a| format!("{}/{}", a.bundle, a.bundle_version)),
                    classes: r
                        .action
                        .as_ref()
                        .map_or_else(Vec::new, |a| a.classes.clone()),
                    late: r.late,
                }
            })
            .collect();
        Snapshot {
            swarm: swarm.to_owned(),
            source: self.source.map(|s| match s {
                PoseSource::Simulator => "simulator".to_owned(),
                PoseSource::Capture => "capture".to_owned(),
            }),
            scene: self.scene.as_ref().map(scene_view),
            episode: self.episode,
            step: self.step,
            frames: self.frames,
            steps_total: self.steps_total,
            contacts_episode: self.contacts_episode,
            contacts_total: self.contacts_total,
            prey: self.prey,
            target: self.target,
            agreement: agreement(&robots),
            robots,
            episodes: self
                .episodes
                .iter()
                .map(|e| EpisodeView {
                    episode: e.episode,
                    steps: e.steps,
                    success: e.success,
                    collisions: e.collisions,
                    late_ticks: e.late_ticks,
                })
                .collect(),
            admin,
            dropped: self.dropped,
        }
    }
}

/// Per layer, the share of robots (of those with classes) in the layer's most common class.
pub fn agreement(robots: &[RobotView]) -> Vec<f32> {
    let layers = robots.iter().map(|r| r.classes.len()).max().unwrap_or(0);
    (0..layers)
        .map(|layer| {
            let mut counts: HashMap<u32, usize> = HashMap::new();
            for r in robots {
                if let Some(&c) = r.classes.get(layer) {
                    *counts.entry(c).or_default() += 1;
                }
            }
            let total: usize = counts.values().sum();
            let top = counts.values().copied().max().unwrap_or(0);
            if total == 0 {
                0.0
            } else {
                top as f32 / total as f32
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::{StageLatency, WIRE_VERSION, pose};

    fn status(robot: &str, interventions: u64) -> StatusMsg {
        StatusMsg {
            wire: WIRE_VERSION,
            robot: robot.into(),
            stamp_ns: 0,
            mode: RobotMode::Stopped,
            reason: Some("no fresh action".into()),
            ticks: 10,
            interventions,
            dropped: 0,
            stopped_ticks: 1,
            latency: vec![StageLatency {
                stage: "total".into(),
                count: 5,
                p50_us: 1500.0,
                p99_us: 4000.0,
                max_us: 5000.0,
            }],
        }
    }

    fn state(episode: u64, step: u32, x: f32) -> SimStateMsg {
        SimStateMsg {
            wire: WIRE_VERSION,
            episode,
            step,
            stamp_ns: 0,
            robots: vec!["a".into(), "b".into()],
            poses: vec![pose(x, 0.0, 0.5), pose(-x, 0.0, 0.0)],
            prey: None,
            target: None,
            robot_contacts: 1,
            obstacle_contacts: 0,
            late_robots: vec!["b".into()],
        }
    }

    #[test]
    fn states_build_trails_and_a_new_episode_clears_them() {
        let mut live = Live::new(None);
        let now = Instant::now();
        for step in 1..=(TRAIL_LENGTH as u32 + 5) {
            live.on_sim_state(&state(0, step, step as f32 * 0.01), now);
        }
        let snap = live.snapshot("s", false, now);
        assert_eq!(snap.robots.len(), 2);
        assert_eq!(snap.robots[0].trail.len(), TRAIL_LENGTH);
        assert_eq!(snap.robots[0].pose.unwrap()[2], 0.5);
        assert!(snap.robots[1].late && !snap.robots[0].late);
        assert_eq!(snap.contacts_episode, TRAIL_LENGTH as u64 + 5);
        live.on_sim_state(&state(1, 1, 0.0), now);
        let snap = live.snapshot("s", false, now);
        assert_eq!(snap.robots[0].trail.len(), 1);
        assert_eq!(snap.contacts_episode, 1);
        assert_eq!(snap.contacts_total, TRAIL_LENGTH as u64 + 6);
        assert_eq!(snap.source.as_deref(), Some("simulator"));
    }

    #[test]
    fn new_interventions_highlight_for_a_while_and_statuses_go_stale() {
        let mut live = Live::new(None);
        let t0 = Instant::now();
        live.on_status(status("a", 3), t0);
        assert!(!live.snapshot("s", false, t0).robots[0].filtering);
        live.on_status(status("a", 4), t0);
        let snap = live.snapshot("s", false, t0);
        assert!(snap.robots[0].filtering);
        assert_eq!(snap.robots[0].mode, "stopped");
        assert_eq!(snap.robots[0].latency_ms, Some([1.5, 4.0]));
        let later = t0 + STATUS_STALE + Duration::from_millis(1);
        let snap = live.snapshot("s", false, later);
        assert!(!snap.robots[0].filtering);
        assert_eq!(snap.robots[0].mode, "unknown");
    }

    #[test]
    fn capture_poses_give_way_to_the_simulator() {
        let mut live = Live::new(None);
        let t0 = Instant::now();
        let capture = |body: &str, x| PoseMsg {
            wire: WIRE_VERSION,
            body: body.into(),
            stamp_ns: 0,
            pose: pose(x, 1.0, 0.0),
        };
        live.on_capture_pose(&capture("a", 0.3), t0);
        live.on_capture_pose(&capture("prey", 0.7), t0);
        let snap = live.snapshot("s", false, t0);
        assert_eq!(snap.source.as_deref(), Some("capture"));
        assert_eq!(snap.robots[0].pose.unwrap()[0], 0.3);
        assert_eq!(snap.prey, Some([0.7, 1.0]));
        live.on_sim_state(&state(0, 1, 0.1), t0);
        live.on_capture_pose(&capture("a", 0.9), t0);
        assert_eq!(
            live.snapshot("s", false, t0).robots[0].pose.unwrap()[0],
            0.1
        );
    }

    #[test]
    fn agreement_is_the_modal_share_per_layer() {
        let robot = |classes: Vec<u32>| RobotView {
            id: String::new(),
            pose: None,
            trail: Vec::new(),
            mode: String::new(),
            reason: None,
            filtering: false,
            interventions: 0,
            ticks: 0,
            latency_ms: None,
            bundle: None,
            classes,
            late: false,
        };
        let robots = [
            robot(vec![1, 2]),
            robot(vec![1, 3]),
            robot(vec![0, 4]),
            robot(vec![1, 5]),
        ];
        assert_eq!(agreement(&robots), vec![0.75, 0.25]);
        assert!(agreement(&[robot(vec![])]).is_empty());
    }
}
