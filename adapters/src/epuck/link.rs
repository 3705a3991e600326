//! The TCP link to one E-puck2: connects, reconnects with backoff, streams commands out and
//! sensor packets in, and says when it is down.
//!
//! A background thread owns the connection. It connects (exponential backoff from
//! [`LinkConfig::backoff_min`] to [`LinkConfig::backoff_max`]), sends a stop command first
//! (the firmware streams nothing before a first command, and a robot that lost its link
//! must not drive on its last speed when it comes back), then reads: every complete packet
//! is parsed whatever the TCP segmentation. The link counts as down when the socket fails,
//! when the robot sends a byte that starts no packet (the stream is out of step: the link
//! is dropped and reopened), or when nothing arrived for [`LinkConfig::silence_timeout`].
//!
//! The firmware answers every command with one packet, so the link also knows how late the
//! robot is: [`EpuckLink::too_slow`] says so when a command went unanswered, or was answered,
//! later than [`LinkConfig::max_latency`] (a slow or half-open Wi-Fi); the connection stays
//! open so the stop the runtime then sends still goes out.

use super::protocol::{Command, PacketReader, RobotPacket, SensorPacket};
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How the link connects and decides it is down.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    /// The robot's address, `host:port` (the firmware listens on port 1000).
    pub address: String,
    /// First wait after a failed connection; doubled after each failure.
    pub backoff_min: Duration,
    /// Longest wait between connection attempts.
    pub backoff_max: Duration,
    /// Connection attempts give up after this long.
    pub connect_timeout: Duration,
    /// No packet for this long while commands go out: the link is down.
    pub silence_timeout: Duration,
    /// A command unanswered, or answered, after this long: the link is too slow to drive on.
    pub max_latency: Duration,
}

impl LinkConfig {
    /// Backoff 50 ms to 2 s, 1 s to connect, down after 1 s of silence, too slow from 200 ms.
    pub fn new(address: &str) -> Self {
        Self {
            address: address.to_owned(),
            backoff_min: Duration::from_millis(50),
            backoff_max: Duration::from_secs(2),
            connect_timeout: Duration::from_secs(1),
            silence_timeout: Duration::from_secs(1),
            max_latency: Duration::from_millis(200),
        }
    }
}

#[derive(Default)]
struct Shared {
    stream: Mutex<Option<TcpStream>>,
    sensors: Mutex<Option<(SensorPacket, Instant)>>,
    last_packet: Mutex<Option<Instant>>,
    /// When each command not yet answered on this connection went out, oldest first, and
    /// the latest round trip measured.
    unanswered: Mutex<(std::collections::VecDeque<Instant>, Duration)>,
    down_reason: Mutex<String>,
    connections: AtomicU64,
    bad_bytes: AtomicU64,
    shutdown: AtomicBool,
}

impl Shared {
    fn mark_down(&self, reason: String) {
        if let Some(stream) = self.stream.lock().expect("link lock").take() {
            let _ = stream.shutdown(Shutdown::Both);
        }
        *self.down_reason.lock().expect("link lock") = reason;
    }
}

/// A link to one E-puck2 over Wi-Fi.
pub struct EpuckLink {
    config: LinkConfig,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl EpuckLink {
    /// Starts connecting to the robot in the background.
    pub fn start(config: LinkConfig) -> Self {
        let shared = Arc::new(Shared::default());
        *shared.down_reason.lock().expect("link lock") = "not connected yet".into();
        let (c, s) = (config.clone(), shared.clone());
        let thread = std::thread::Builder::new()
            .name(format!("epuck-{}", config.address))
            .spawn(move || run(&c, &s))
            .expect("a link thread");
        Self {
            config,
            shared,
            thread: Some(thread),
        }
    }

    /// Why the link is down, or `None` while it is up and the robot is talking.
    pub fn down(&self) -> Option<String> {
        if self.shared.stream.lock().expect("link lock").is_none() {
            return Some(self.shared.down_reason.lock().expect("link lock").clone());
        }
        let last = *self.shared.last_packet.lock().expect("link lock");
        match last {
            Some(t) if t.elapsed() > self.config.silence_timeout => {
                let reason = format!("no packet from the robot for {:?}", t.elapsed());
                self.shared.mark_down(reason.clone());
                Some(reason)
            }
            _ => None,
        }
    }

    /// Sends one command; an error marks the link down (the thread reconnects).
    pub fn send(&self, command: &Command) -> Result<(), String> {
        let mut guard = self.shared.stream.lock().expect("link lock");
        let Some(stream) = guard.as_mut() else {
            return Err(self.shared.down_reason.lock().expect("link lock").clone());
        };
        // Noted before it goes out: the answer may be read before this thread runs again.
        {
            let mut unanswered = self.shared.unanswered.lock().expect("link lock");
            if unanswered.0.len() < MAX_UNANSWERED {
                unanswered.0.push_back(Instant::now());
            }
        }
        if let Err(e) = stream.write_all(&command.encode()) {
            drop(guard);
            let reason = format!("sending to {}: {e}", self.config.address);
            self.shared.mark_down(reason.clone());
            return Err(reason);
        }
        Ok(())
    }

    /// How late the robot is: the age of the oldest unanswered command, or the latest round
    /// trip if longer.
    pub fn latency(&self) -> Duration {
        let unanswered = self.shared.unanswered.lock().expect("link lock");
        let waiting = unanswered
            .0
            .front()
            .map_or(Duration::ZERO, |sent| sent.elapsed());
        waiting.max(unanswered.1)
    }

    /// Why the link is too slow to drive on (its latency over [`LinkConfig::max_latency`]),
    /// or `None`. The connection stays open: commands still go out.
    pub fn too_slow(&self) -> Option<String> {
        let latency = self.latency();
        (latency > self.config.max_latency).then(|| {
            format!(
                "{} answers {} ms late (limit {} ms)",
                self.config.address,
                latency.as_millis(),
                self.config.max_latency.as_millis()
            )
        })
    }

    /// The newest sensor packet and when it arrived.
    pub fn sensors(&self) -> Option<(SensorPacket, Instant)> {
        *self.shared.sensors.lock().expect("link lock")
    }

    /// Connections on which the robot answered, so far (the first one included).
    pub fn connections(&self) -> u64 {
        self.shared.connections.load(Ordering::Relaxed)
    }

    /// Bytes from the robot that started no packet (each dropped the connection).
    pub fn bad_bytes(&self) -> u64 {
        self.shared.bad_bytes.load(Ordering::Relaxed)
    }
}

impl Drop for EpuckLink {
    fn drop(&mut self) {
        // Stop the wheels before letting go of the robot.
        let _ = self.send(&Command::drive(0, 0));
        self.shared.shutdown.store(true, Ordering::Relaxed);
        self.shared.mark_down("link closed".into());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Commands remembered while unanswered; more than a link ever has in flight when it works.
const MAX_UNANSWERED: usize = 256;

fn resolve(address: &str) -> Result<SocketAddr, String> {
    address
        .to_socket_addrs()
        .map_err(|e| format!("resolving {address}: {e}"))?
        .next()
        .ok_or_else(|| format!("{address} resolves to no address"))
}

fn run(config: &LinkConfig, shared: &Shared) {
    let mut backoff = config.backoff_min;
    while !shared.shutdown.load(Ordering::Relaxed) {
        let connected = resolve(&config.address).and_then(|addr| {
            TcpStream::connect_timeout(&addr, config.connect_timeout)
                .map_err(|e| format!("connecting to {}: {e}", config.address))
        });
        let stream = match connected {
            Ok(s) => s,
            Err(reason) => {
                *shared.down_reason.lock().expect("link lock") = reason;
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(config.backoff_max);
                continue;
            }
        };
        backoff = config.backoff_min;
        if let Err(reason) = serve(config, shared, stream) {
            shared.mark_down(reason);
        }
    }
}

/// Talks over one connection until it fails.
fn serve(config: &LinkConfig, shared: &Shared, mut stream: TcpStream) -> Result<(), String> {
    let io = |e: std::io::Error| format!("{}: {e}", config.address);
    stream.set_nodelay(true).map_err(io)?;
    stream
        .set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(io)?;
    // A send never blocks a tick for long, even on a link whose buffers are full.
    stream
        .set_write_timeout(Some(Duration::from_millis(20)))
        .map_err(io)?;
    *shared.unanswered.lock().expect("link lock") =
        (std::iter::once(Instant::now()).collect(), Duration::ZERO);
    stream
        .write_all(&Command::drive(0, 0).encode())
        .map_err(io)?;
    // Up, for senders, once the robot answered on this connection.
    *shared.down_reason.lock().expect("link lock") = format!(
        "{} accepted the connection but sent nothing yet",
        config.address
    );
    let mut writer = Some(stream.try_clone().map_err(io)?);
    let opened = Instant::now();
    let mut reader = PacketReader::new();
    let mut buffer = vec![0u8; 64 * 1024];
    loop {
        if shared.shutdown.load(Ordering::Relaxed) {
            return Ok(());
        }
        if writer.is_none() && shared.stream.lock().expect("link lock").is_none() {
            return Err(shared.down_reason.lock().expect("link lock").clone());
        }
        if writer.is_some() && opened.elapsed() > config.silence_timeout {
            return Err(format!(
                "{} accepted the connection but sent nothing for {:?}",
                config.address, config.silence_timeout
            ));
        }
        match stream.read(&mut buffer) {
            Ok(0) => return Err(format!("{} closed the connection", config.address)),
            Ok(n) => reader.feed(&buffer[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => continue,
            Err(e) => return Err(io(e)),
        }
        loop {
            match reader.next_packet() {
                Ok(Some(packet)) => {
                    let now = Instant::now();
                    *shared.last_packet.lock().expect("link lock") = Some(now);
                    {
                        let mut unanswered = shared.unanswered.lock().expect("link lock");
                        if let Some(sent) = unanswered.0.pop_front() {
                            unanswered.1 = now - sent;
                        }
                    }
                    if let Some(w) = writer.take() {
                        *shared.stream.lock().expect("link lock") = Some(w);
                        shared.connections.fetch_add(1, Ordering::Relaxed);
                        tracing::info!(address = %config.address, "e-puck link up");
                    }
                    if let RobotPacket::Sensors(s) = packet {
                        *shared.sensors.lock().expect("link lock") = Some((s, now));
                    }
                }
                Ok(None) => break,
                Err(unknown) => {
                    shared.bad_bytes.fetch_add(1, Ordering::Relaxed);
                    return Err(format!("{}: {unknown}; reconnecting", config.address));
                }
            }
        }
    }
}
