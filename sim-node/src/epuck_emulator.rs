//! An E-puck2 emulator: the firmware's Wi-Fi protocol on one TCP port per robot, the
//! simulator's dynamics behind it, and the motion-capture poses a tracking system would
//! publish, so the hardware adapter and the whole runtime can be tested without robots.
//!
//! Per robot it accepts one client at a time (a new client replaces the old one, as the
//! firmware does), reads 21-byte commands (a byte that starts none is skipped and
//! counted), and answers each command with what it requests: the sensor packet (step
//! counters integrated from the wheel speeds, time-of-flight distance to the wall ahead,
//! battery), the image (black), or `0x03` when it requests neither. A robot whose client
//! is gone stops. The world advances in real time at the task's control rate and, after
//! every tick, publishes each robot's pose (and the prey's) on
//! `hcswarm/<swarm>/mocap/<body>/pose`, the ground truth on `.../sim/state` and finished
//! episodes on `.../sim/episode`, like the simulator node.

use crate::NodeError;
use crate::node::{SimNodeReport, TruthPublisher};
use hcswarm_adapters::epuck::protocol::{
    COMMAND_ID, COMMAND_SIZE, Command, EMPTY_ID, IMAGE_ID, IMAGE_SIZE, REQUEST_IMAGE,
    REQUEST_SENSORS, SENSORS_ID, SensorPacket,
};
use hcswarm_adapters::mocap::PREY_BODY;
use hcswarm_core::{
    Point, PoseExt, PoseMsg, SwarmKeys, WIRE_VERSION, WheelSpeeds, WireMessage, pose,
};
use hcswarm_sim::Env;
use hcswarm_task::{TaskConfig, default_robot_ids};
use hcswarm_transport::{ZenohEndpoints, now_ns, open_session};
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Everything an emulator runs with.
#[derive(Clone, Debug)]
pub struct EmulatorConfig {
    pub swarm: String,
    pub task: TaskConfig,
    pub seed: u64,
    /// Robot ids (and motion-capture body names), one per robot. By default `robot-0`, ...
    pub robots: Vec<String>,
    /// Where each robot's firmware listens, in robot order (port 0: any free port).
    pub listen: Vec<SocketAddr>,
    /// Stop after this many episodes (`None`: run until stopped).
    pub episodes: Option<u64>,
    /// How long to wait for every robot's client before the first tick.
    pub ready_timeout: Duration,
    /// What a robot does when its client goes away. By default it stops.
    pub link_loss: LinkLoss,
    pub zenoh: ZenohEndpoints,
}

/// What an emulated robot does when its Wi-Fi client closes, drops or falls silent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LinkLoss {
    /// The robot stops (a firmware with a watchdog; the emulator's default).
    #[default]
    Stops,
    /// The robot keeps its last wheel speeds, as the E-puck2's STM32 firmware does: it
    /// applies each command's speeds and blocks reading the next one, with no timeout
    /// (docs/runtime.md, "What the E-puck2 does with a silent or closed client").
    KeepsLastSpeeds,
    /// The robot stops when its client goes away or no command arrived for this long (a
    /// firmware with a command watchdog, as the stock one has not).
    Watchdog(Duration),
}

impl EmulatorConfig {
    /// Robots `robot-0..` on `127.0.0.1` from `first_port` up (0: free ports), one episode.
    pub fn new(swarm: &str, task: TaskConfig, first_port: u16, zenoh: ZenohEndpoints) -> Self {
        let n = task.n_agents;
        Self {
            swarm: swarm.to_owned(),
            robots: default_robot_ids(n),
            listen: (0..n)
                .map(|i| {
                    let port = if first_port == 0 {
                        0
                    } else {
                        first_port + i as u16
                    };
                    SocketAddr::from(([127, 0, 0, 1], port))
                })
                .collect(),
            task,
            seed: 1,
            episodes: Some(1),
            ready_timeout: Duration::from_secs(30),
            link_loss: LinkLoss::default(),
            zenoh,
        }
    }
}

/// What one robot's firmware holds.
#[derive(Default)]
struct Firmware {
    wheels: WheelSpeeds,
    sensors: SensorPacket,
    client: Option<TcpStream>,
    /// A client sent a first command.
    commanded: bool,
    /// When the last command took effect, and when it had reached the robot's socket.
    last_command: Option<Instant>,
    arrived: Option<Instant>,
}

struct Shared {
    robots: Vec<Mutex<Firmware>>,
    /// Until then every connection is closed as soon as it is accepted.
    refuse_until: Mutex<Option<Instant>>,
    /// Per robot: until then its poses are not published (a body the capture system lost).
    hidden_until: Mutex<Vec<Option<Instant>>>,
    /// Per robot: until then its link is half-open (nothing read, nothing answered, new
    /// connections refused).
    stalled_until: Mutex<Vec<Option<Instant>>>,
    /// How long after arriving a command takes effect and is answered (a slow link).
    delay: Mutex<Duration>,
    bad_bytes: AtomicU64,
    stop: AtomicBool,
    link_loss: LinkLoss,
}

impl Shared {
    /// What robot `fw` drives at now, with or without a client.
    fn applied(&self, fw: &Firmware) -> WheelSpeeds {
        match self.link_loss {
            LinkLoss::KeepsLastSpeeds => fw.wheels,
            LinkLoss::Stops if fw.client.is_some() => fw.wheels,
            LinkLoss::Watchdog(limit)
                if fw.client.is_some() && fw.last_command.is_some_and(|t| t.elapsed() <= limit) =>
            {
                fw.wheels
            }
            _ => WheelSpeeds::STOP,
        }
    }

    /// The client went away: the robot stops, unless it keeps its last speeds.
    fn client_gone(&self, fw: &mut Firmware) {
        if self.link_loss != LinkLoss::KeepsLastSpeeds {
            fw.wheels = WheelSpeeds::STOP;
        }
    }

    fn stalled(&self, i: usize) -> bool {
        self.stalled_until.lock().expect("emulator lock")[i].is_some_and(|t| Instant::now() < t)
    }
}

/// Stops a running emulator's world after its current tick.
pub struct EmulatorStopper(Arc<Shared>);

impl EmulatorStopper {
    pub fn stop(&self) {
        self.0.stop.store(true, Ordering::Relaxed);
    }
}

/// A running emulator.
pub struct EpuckEmulator {
    addresses: Vec<SocketAddr>,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
    world: Option<JoinHandle<Result<SimNodeReport, NodeError>>>,
}

impl EpuckEmulator {
    /// Binds every robot's port and starts the world; it ticks once every robot's client
    /// sent a first command.
    pub fn start(config: EmulatorConfig) -> Result<Self, NodeError> {
        let n = config.task.n_agents;
        if config.robots.len() != n || config.listen.len() != n {
            return Err(NodeError::Team(format!(
                "{} robot ids and {} addresses for a team of {n}",
                config.robots.len(),
                config.listen.len()
            )));
        }
        let shared = Arc::new(Shared {
            robots: (0..n).map(|_| Mutex::new(Firmware::default())).collect(),
            bad_bytes: AtomicU64::new(0),
            stop: AtomicBool::new(false),
            link_loss: config.link_loss,
            refuse_until: Mutex::new(None),
            hidden_until: Mutex::new(vec![None; n]),
            stalled_until: Mutex::new(vec![None; n]),
            delay: Mutex::new(Duration::ZERO),
        });
        let mut addresses = Vec::with_capacity(n);
        let mut threads = Vec::with_capacity(n);
        for (i, addr) in config.listen.iter().enumerate() {
            let listener = TcpListener::bind(addr).map_err(|source| NodeError::Bind {
                addr: *addr,
                source,
            })?;
            let bind_error = |source| NodeError::Bind {
                addr: *addr,
                source,
            };
            listener.set_nonblocking(true).map_err(bind_error)?;
            addresses.push(listener.local_addr().map_err(bind_error)?);
            let s = shared.clone();
            threads.push(std::thread::spawn(move || accept(i, &listener, &s)));
        }
        let s = shared.clone();
        let world = std::thread::spawn(move || run_world(&config, &s));
        Ok(Self {
            addresses,
            shared,
            threads,
            world: Some(world),
        })
    }

    /// Where each robot's firmware listens, in robot order.
    pub fn addresses(&self) -> &[SocketAddr] {
        &self.addresses
    }

    /// Closes every robot's connection now, as a Wi-Fi drop would.
    pub fn drop_links(&self) {
        for robot in &self.shared.robots {
            let mut fw = robot.lock().expect("firmware lock");
            if let Some(client) = fw.client.take() {
                let _ = client.shutdown(Shutdown::Both);
            }
            self.shared.client_gone(&mut fw);
        }
    }

    /// Closes every robot's connection and refuses new ones for `outage`, as robots that
    /// left Wi-Fi range would.
    pub fn cut_links(&self, outage: Duration) {
        *self.shared.refuse_until.lock().expect("emulator lock") = Some(Instant::now() + outage);
        self.drop_links();
    }

    /// Makes robot `robot`'s link half-open for `outage`: its firmware reads none of the
    /// host's commands and answers none, the connection stays open (the host's writes pile
    /// up in the socket), new connections are refused; afterwards it reads what piled up.
    pub fn stall_link(&self, robot: usize, outage: Duration) {
        self.shared.stalled_until.lock().expect("emulator lock")[robot] =
            Some(Instant::now() + outage);
    }

    /// Makes every robot's link slow: a command takes effect, and is answered, `delay` after
    /// it arrived (`Duration::ZERO`: a good link again).
    pub fn slow_links(&self, delay: Duration) {
        *self.shared.delay.lock().expect("emulator lock") = delay;
    }

    /// Stops publishing robot `robot`'s poses for `outage`, as a capture system that lost
    /// the body would; the robot itself drives on as commanded.
    pub fn hide_poses(&self, robot: usize, outage: Duration) {
        self.shared.hidden_until.lock().expect("emulator lock")[robot] =
            Some(Instant::now() + outage);
    }

    /// The wheel speeds robot `robot`'s firmware applies now.
    pub fn wheels(&self, robot: usize) -> WheelSpeeds {
        let fw = self.shared.robots[robot].lock().expect("firmware lock");
        self.shared.applied(&fw)
    }

    /// What robot `robot` drives at now and how long ago that command reached it (its link
    /// delay included; `None` before its first command), read under one lock, so a watcher
    /// never pairs speeds with another moment's age.
    pub fn wheels_and_command_age(&self, robot: usize) -> (WheelSpeeds, Option<Duration>) {
        let fw = self.shared.robots[robot].lock().expect("firmware lock");
        (self.shared.applied(&fw), fw.arrived.map(|t| t.elapsed()))
    }

    /// Bytes received that started no command.
    pub fn bad_bytes(&self) -> u64 {
        self.shared.bad_bytes.load(Ordering::Relaxed)
    }

    /// Waits for the configured episodes (or for [`EpuckEmulator::stop`]) and shuts down.
    pub fn join(mut self) -> Result<SimNodeReport, NodeError> {
        let report = self
            .world
            .take()
            .expect("joined once")
            .join()
            .map_err(|_| NodeError::Panicked)?;
        self.shutdown();
        report
    }

    /// Asks the world to stop after its current tick.
    pub fn stop(&self) {
        self.shared.stop.store(true, Ordering::Relaxed);
    }

    /// A handle that stops the world from another thread (a signal handler).
    pub fn stopper(&self) -> EmulatorStopper {
        EmulatorStopper(self.shared.clone())
    }

    fn shutdown(&mut self) {
        self.stop();
        self.drop_links();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for EpuckEmulator {
    fn drop(&mut self) {
        self.shutdown();
        if let Some(w) = self.world.take() {
            let _ = w.join();
        }
    }
}

/// Accepts robot `i`'s clients, one at a time, each served on its own thread.
fn accept(i: usize, listener: &TcpListener, shared: &Arc<Shared>) {
    let mut served: Vec<JoinHandle<()>> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                let refusing = shared.stalled(i)
                    || shared
                        .refuse_until
                        .lock()
                        .expect("emulator lock")
                        .is_some_and(|until| Instant::now() < until);
                if refusing {
                    let _ = stream.shutdown(Shutdown::Both);
                    continue;
                }
                let s = shared.clone();
                served.push(std::thread::spawn(move || serve(i, stream, &s)));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => tracing::warn!(robot = i, "accept: {e}"),
        }
        served.retain(|t| !t.is_finished());
    }
    for t in served {
        let _ = t.join();
    }
}

/// One client of robot `i`: commands in, the packets they request out.
fn serve(i: usize, stream: TcpStream, shared: &Shared) {
    let Ok(writer) = stream.try_clone() else {
        return;
    };
    let _ = stream.set_nodelay(true);
    let _ = stream.set_read_timeout(Some(Duration::from_millis(5)));
    {
        let mut fw = shared.robots[i].lock().expect("firmware lock");
        if let Some(old) = fw.client.replace(writer) {
            let _ = old.shutdown(Shutdown::Both);
        }
        shared.client_gone(&mut fw);
    }
    let mut stream = stream;
    let mut pending: Vec<u8> = Vec::with_capacity(2 * COMMAND_SIZE);
    let mut buffer = [0u8; 1024];
    // Commands read but not yet in effect (a slow link), with their arrival.
    let mut in_flight: std::collections::VecDeque<(Instant, Command)> = Default::default();
    while !shared.stop.load(Ordering::Relaxed) {
        if shared.stalled(i) {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        if apply_due(i, &mut in_flight, shared).is_err() {
            return;
        }
        match stream.read(&mut buffer) {
            Ok(0) => break,
            Ok(n) => pending.extend_from_slice(&buffer[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => continue,
            Err(_) => break,
        }
        loop {
            // Resynchronise on the command header.
            let skip = pending
                .iter()
                .position(|&b| b == COMMAND_ID)
                .unwrap_or(pending.len());
            if skip > 0 {
                shared.bad_bytes.fetch_add(skip as u64, Ordering::Relaxed);
                pending.drain(..skip);
            }
            if pending.len() < COMMAND_SIZE {
                break;
            }
            let bytes: [u8; COMMAND_SIZE] = pending[..COMMAND_SIZE].try_into().expect("sized");
            pending.drain(..COMMAND_SIZE);
            let command = Command::decode(&bytes).expect("starts with the header");
            in_flight.push_back((Instant::now(), command));
        }
        if apply_due(i, &mut in_flight, shared).is_err() {
            return;
        }
    }
    let mut fw = shared.robots[i].lock().expect("firmware lock");
    shared.client_gone(&mut fw);
}

/// Applies, in order, the commands whose link delay has passed.
fn apply_due(
    i: usize,
    in_flight: &mut std::collections::VecDeque<(Instant, Command)>,
    shared: &Shared,
) -> std::io::Result<()> {
    if shared.stalled(i) {
        return Ok(());
    }
    let delay = *shared.delay.lock().expect("emulator lock");
    while in_flight
        .front()
        .is_some_and(|(arrived, _)| arrived.elapsed() >= delay)
    {
        let (arrived, command) = in_flight.pop_front().expect("a command in flight");
        reply(i, &command, arrived, shared)?;
    }
    Ok(())
}

/// Applies a command that reached the robot at `arrived`, and answers it.
fn reply(i: usize, command: &Command, arrived: Instant, shared: &Shared) -> std::io::Result<()> {
    let mut fw = shared.robots[i].lock().expect("firmware lock");
    // `Command::encode` clamps to the firmware's limit; a raw client may not.
    let limit = f32::from(hcswarm_adapters::epuck::protocol::FIRMWARE_SPEED_LIMIT);
    fw.wheels = WheelSpeeds {
        left: f32::from(command.left).clamp(-limit, limit),
        right: f32::from(command.right).clamp(-limit, limit),
    };
    fw.commanded = true;
    fw.last_command = Some(Instant::now());
    fw.arrived = Some(arrived);
    let mut out = Vec::new();
    if command.request & REQUEST_SENSORS != 0 {
        out.push(SENSORS_ID);
        out.extend_from_slice(&fw.sensors.encode());
    }
    if command.request & REQUEST_IMAGE != 0 {
        out.push(IMAGE_ID);
        out.resize(out.len() + IMAGE_SIZE, 0);
    }
    if out.is_empty() {
        out.push(EMPTY_ID);
    }
    match fw.client.as_mut() {
        Some(client) => client.write_all(&out),
        None => Err(ErrorKind::NotConnected.into()),
    }
}

/// The world: real-time ticks, poses out.
fn run_world(config: &EmulatorConfig, shared: &Shared) -> Result<SimNodeReport, NodeError> {
    let zenoh = |e: zenoh::Error| NodeError::Zenoh(e.to_string());
    let keys = SwarmKeys::new(&config.swarm)?;
    let mut pose_keys = Vec::with_capacity(config.robots.len());
    for id in &config.robots {
        pose_keys.push(keys.mocap_pose(id).map_err(NodeError::from)?);
    }
    let prey_key = keys.mocap_pose(PREY_BODY).map_err(NodeError::from)?;
    let truth = TruthPublisher::new(&keys, &config.robots, &config.task, config.seed)?;
    let session = open_session(&config.zenoh).map_err(zenoh)?;
    let mut env = Env::new(config.task.clone(), config.seed).map_err(NodeError::from)?;
    let calibration = config.task.calibration;
    let dt = config.task.control_period_s;
    let period = Duration::from_secs_f32(dt);
    let n = config.robots.len();

    let publish_poses = |env: &Env| -> Result<(), NodeError> {
        let stamp_ns = now_ns();
        let now = Instant::now();
        let hidden = shared.hidden_until.lock().expect("emulator lock").clone();
        for (i, (key, (id, robot))) in pose_keys
            .iter()
            .zip(config.robots.iter().zip(&env.world().robots))
            .enumerate()
        {
            if hidden[i].is_some_and(|until| now < until) {
                continue;
            }
            let msg = PoseMsg {
                wire: WIRE_VERSION,
                body: id.clone(),
                stamp_ns,
                pose: robot.pose,
            };
            session.put(key, msg.to_bytes()).wait().map_err(zenoh)?;
        }
        if let Some(prey) = env.prey() {
            let msg = PoseMsg {
                wire: WIRE_VERSION,
                body: PREY_BODY.into(),
                stamp_ns,
                pose: pose(prey.position.x, prey.position.y, 0.0),
            };
            session
                .put(&prey_key, msg.to_bytes())
                .wait()
                .map_err(zenoh)?;
        }
        Ok(())
    };

    // Poses flow from the start, so runtimes get a fix; time starts once every robot's
    // client commanded it.
    let ready_deadline = Instant::now() + config.ready_timeout;
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            return Ok(SimNodeReport::default());
        }
        publish_poses(&env)?;
        if shared
            .robots
            .iter()
            .all(|r| r.lock().expect("firmware lock").commanded)
        {
            break;
        }
        if Instant::now() >= ready_deadline {
            return Err(NodeError::NotReady(format!(
                "not every robot got a command after {:?}",
                config.ready_timeout
            )));
        }
        std::thread::sleep(period);
    }

    let mut report = SimNodeReport::default();
    let mut episode = 0u64;
    let mut steps_counted = vec![[0.0f64; 2]; n];
    let mut next_tick = Instant::now() + period;
    let mut wheels = vec![WheelSpeeds::STOP; n];
    while !shared.stop.load(Ordering::Relaxed) {
        std::thread::sleep(next_tick.saturating_duration_since(Instant::now()));
        next_tick += period;
        for (w, robot) in wheels.iter_mut().zip(&shared.robots) {
            *w = shared.applied(&robot.lock().expect("firmware lock"));
        }
        let outcome = env.step_wheels(&wheels);
        let world = env.world();
        for (i, robot) in world.robots.iter().enumerate() {
            // The motors' step counters, from the speeds the world applied.
            let applied = calibration.saturate(wheels[i]);
            steps_counted[i][0] += f64::from(applied.left * dt);
            steps_counted[i][1] += f64::from(applied.right * dt);
            let here = robot.position();
            let ahead = wall_distance_ahead(world.half_extent, here, robot.pose.forward());
            let mut fw = shared.robots[i].lock().expect("firmware lock");
            fw.sensors = SensorPacket {
                tof_mm: (ahead * 1000.0).clamp(0.0, 2000.0) as u16,
                steps: steps_counted[i].map(|s| s.round() as i64 as i16),
                battery: 3800,
                ..SensorPacket::default()
            };
        }
        publish_poses(&env)?;
        if let Some(end) = truth.publish(&session, &env, &outcome, episode, Vec::new(), 0)? {
            report.episodes.push(end);
            episode += 1;
            env.reset();
            if config.episodes.is_some_and(|e| episode >= e) {
                break;
            }
        }
    }
    report.dropped = shared.bad_bytes.load(Ordering::Relaxed);
    Ok(report)
}

/// Distance from `p` along `dir` (unit) to the square arena's boundary.
fn wall_distance_ahead(h: f32, p: Point, dir: hcswarm_core::Vec2) -> f32 {
    let along = |x: f32, d: f32| {
        if d > 1e-6 {
            (h - x) / d
        } else if d < -1e-6 {
            (-h - x) / d
        } else {
            f32::INFINITY
        }
    };
    along(p.x, dir.x).min(along(p.y, dir.y)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_adapters::epuck::link::{EpuckLink, LinkConfig};
    use hcswarm_adapters::epuck::protocol::{PacketReader, RobotPacket, SENSORS_SIZE};
    use hcswarm_core::Task;
    use hcswarm_transport::loopback::ANY_LOOPBACK_PORT;

    /// The emulator's session, on a loopback port the operating system picks (nothing
    /// connects to it here). Its robots, from first port 0, listen on ports picked the same
    /// way, which `addresses()` reads back.
    fn zenoh() -> ZenohEndpoints {
        ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[])
    }

    fn emulator(n: usize) -> EpuckEmulator {
        let mut config =
            EmulatorConfig::new("emu", TaskConfig::new(Task::Rendezvous, n), 0, zenoh());
        config.ready_timeout = Duration::from_secs(30);
        EpuckEmulator::start(config).unwrap()
    }

    /// One emulated robot whose firmware does `link_loss` when its client goes away.
    fn one_robot(link_loss: LinkLoss) -> EpuckEmulator {
        let mut config =
            EmulatorConfig::new("emu", TaskConfig::new(Task::Rendezvous, 1), 0, zenoh());
        config.link_loss = link_loss;
        EpuckEmulator::start(config).unwrap()
    }

    fn wait_for(what: &str, mut condition: impl FnMut() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !condition() {
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn read_exactly(stream: &mut TcpStream, n: usize) -> Vec<u8> {
        let mut out = vec![0u8; n];
        stream.read_exact(&mut out).unwrap();
        out
    }

    #[test]
    fn a_raw_client_gets_the_packets_it_requests_whatever_the_segmentation() {
        let emu = emulator(1);
        let mut client = TcpStream::connect(emu.addresses()[0]).unwrap();
        client
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        // Garbage first, then a sensor request split over two writes. The garbage and the
        // request's first part go in one write, which loopback delivers whole: once the
        // firmware has counted the garbage it has read that part too, and the rest comes in
        // a read of its own.
        let sensors = Command::drive(300, -300).encode();
        client
            .write_all(&[&[0x00, 0x42, 0x13][..], &sensors[..7]].concat())
            .unwrap();
        client.flush().unwrap();
        wait_for("the garbage read", || emu.bad_bytes() == 3);
        client.write_all(&sensors[7..]).unwrap();
        let reply = read_exactly(&mut client, 1 + SENSORS_SIZE);
        assert_eq!(reply[0], SENSORS_ID);
        // Two commands in one write: one asks for nothing, one for an image.
        let nothing = Command {
            request: 0,
            ..Command::default()
        }
        .encode();
        let image = Command {
            request: REQUEST_IMAGE,
            ..Command::default()
        }
        .encode();
        client.write_all(&[nothing, image].concat()).unwrap();
        assert_eq!(read_exactly(&mut client, 1), [EMPTY_ID]);
        let image = read_exactly(&mut client, 1 + IMAGE_SIZE);
        assert_eq!(image[0], IMAGE_ID);
        assert_eq!(emu.bad_bytes(), 3);
        // The parser splits the same bytes back into packets fed one byte at a time.
        let mut reader = PacketReader::new();
        let mut packets = Vec::new();
        for b in reply.iter().chain(&[EMPTY_ID]) {
            reader.feed(&[*b]);
            while let Some(p) = reader.next_packet().unwrap() {
                packets.push(p);
            }
        }
        assert!(matches!(
            packets[..],
            [RobotPacket::Sensors(_), RobotPacket::Empty]
        ));
    }

    #[test]
    fn the_link_goes_down_on_a_drop_and_comes_back_by_itself() {
        let emu = emulator(1);
        let link = EpuckLink::start(LinkConfig::new(&emu.addresses()[0].to_string()));
        wait_for("the first connection", || {
            link.connections() == 1 && link.sensors().is_some()
        });
        assert_eq!(link.down(), None);
        // The link sees the drop and reconnects by itself (often within a millisecond, too
        // fast to catch it down: the second connection is the proof).
        emu.drop_links();
        wait_for("the reconnection", || {
            link.connections() == 2 && link.down().is_none()
        });
        let (_, before) = link.sensors().unwrap();
        link.send(&Command::drive(100, 100)).unwrap();
        wait_for("a fresh sensor packet", || {
            link.sensors().is_some_and(|(_, at)| at > before)
        });
    }

    #[test]
    fn a_robot_that_keeps_its_last_speeds_drives_on_after_its_client_is_gone() {
        // The firmware's real behaviour: a cut Wi-Fi leaves the robot at its last speeds.
        // Nothing on the host side can stop a robot it cannot reach.
        for (link_loss, keeps) in [(LinkLoss::KeepsLastSpeeds, true), (LinkLoss::Stops, false)] {
            let emu = one_robot(link_loss);
            let mut client = TcpStream::connect(emu.addresses()[0]).unwrap();
            client
                .write_all(&Command::drive(400, 400).encode())
                .unwrap();
            wait_for("the command", || emu.wheels(0).left == 400.0);
            emu.cut_links(Duration::from_secs(5));
            // The quiet window under test: the robot holds (or drops) its speeds for a while
            // after its client is gone, through its firmware's reader seeing the close, an
            // event no test can wait for.
            std::thread::sleep(Duration::from_millis(50));
            assert_eq!(emu.wheels(0).left == 400.0, keeps, "{link_loss:?}");
            drop(client);
        }
    }

    #[test]
    fn on_a_half_open_link_only_a_watchdog_stops_the_robot_and_the_host_sees_it_late() {
        // The connection stays open but the firmware reads and answers nothing for 600 ms.
        for (link_loss, keeps) in [
            (LinkLoss::KeepsLastSpeeds, true),
            (LinkLoss::Stops, true),
            (LinkLoss::Watchdog(Duration::from_millis(100)), false),
        ] {
            let emu = one_robot(link_loss);
            let link = EpuckLink::start(LinkConfig::new(&emu.addresses()[0].to_string()));
            wait_for("the link", || link.down().is_none());
            link.send(&Command::drive(400, 400)).unwrap();
            wait_for("the command", || emu.wheels(0).left == 400.0);
            assert_eq!(link.too_slow(), None, "{link_loss:?}");
            emu.stall_link(0, Duration::from_millis(600));
            // The host sends a stop every 50 ms, as a runtime's ticks would.
            for _ in 0..6 {
                link.send(&Command::drive(0, 0)).unwrap();
                std::thread::sleep(Duration::from_millis(50));
            }
            assert_eq!(emu.wheels(0).left == 400.0, keeps, "{link_loss:?}");
            assert!(
                link.too_slow().is_some_and(|r| r.contains("late")),
                "{link_loss:?}: {:?}",
                link.latency()
            );
            // Afterwards the stops that piled up arrive, and the link is quick again.
            wait_for("the stop", || emu.wheels(0) == WheelSpeeds::STOP);
            wait_for("a quick link", || {
                let _ = link.send(&Command::drive(0, 0));
                link.too_slow().is_none()
            });
        }
    }

    #[test]
    fn a_slow_link_delays_every_command_and_the_host_measures_it() {
        let emu = one_robot(LinkLoss::Stops);
        let link = EpuckLink::start(LinkConfig::new(&emu.addresses()[0].to_string()));
        wait_for("the link", || link.down().is_none());
        emu.slow_links(Duration::from_millis(300));
        let sent = Instant::now();
        link.send(&Command::drive(300, 300)).unwrap();
        wait_for("the command", || emu.wheels(0).left == 300.0);
        let took = sent.elapsed();
        assert!(took >= Duration::from_millis(300), "applied after {took:?}");
        wait_for("the answer", || {
            link.latency() >= Duration::from_millis(300)
        });
        assert!(link.too_slow().is_some());
    }

    #[test]
    fn a_link_to_nowhere_says_why_and_backs_off() {
        // Port 0: nothing can listen there (binding it picks another port), so every
        // connection fails, on a port no other test or process can take.
        let link = EpuckLink::start(LinkConfig::new("127.0.0.1:0"));
        wait_for("a connection failure", || {
            link.down().is_some_and(|r| r.contains("connecting"))
        });
        assert_eq!(link.connections(), 0);
        assert!(link.send(&Command::drive(0, 0)).is_err());
    }
}
