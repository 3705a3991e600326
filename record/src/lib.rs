//! Recording a swarm: every message on `hcswarm/<swarm>/**` into an MCAP file, byte for
//! byte, and the file back out over Zenoh with its timing.
//!
//! One MCAP channel per key (the topic is the key), message encoding
//! [`MESSAGE_ENCODING`] (hcswarm's MessagePack wire messages, unchanged); a message's log time
//! is when the recorder received it, its publish time the sender's `stamp_ns` when it has
//! one (the receive time otherwise). Chunked, LZ4-compressed, with a summary, statistics and
//! message indexes, so other MCAP readers open it.
//!
//! Beside the raw channels, [`foxglove`] derives channels that standard tools display
//! (Foxglove's `SceneUpdate` and `FrameTransforms`, per-robot status as flat JSON); replay
//! publishes only the raw ones. [`verify`] re-runs a recorded simulator run.

pub mod foxglove;
mod verify;

pub use verify::{VerifyReport, verify};

use mcap::records::MessageHeader;
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use zenoh::Wait;

/// The message encoding of hcswarm's channels: its MessagePack wire messages.
pub const MESSAGE_ENCODING: &str = "hcswarm-msgpack";

/// Recording or reading a file failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    // The cause is the error's source, which callers print after it.
    #[error("{path}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP recording")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("{0}")]
    Config(String),
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The sender's stamp of a wire message, when it has one.
fn stamp_of(payload: &[u8]) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Stamped {
        stamp_ns: u64,
    }
    rmp_serde::from_slice::<Stamped>(payload)
        .ok()
        .map(|s| s.stamp_ns)
}

/// The writer thread's file and bookkeeping.
struct State {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: HashMap<String, u16>,
    sequence: u32,
    /// The first write error; later messages are not written.
    error: Option<String>,
    deriver: foxglove::Deriver,
    /// The derived channels by topic, and their schemas by name.
    derived_channels: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
}

impl State {
    /// Writes one received message and the channels derived from it.
    fn write(&mut self, key: &str, payload: &[u8], log_time: u64) -> Result<(), mcap::McapError> {
        let channel = match self.channels.get(key) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_channel(0, key, MESSAGE_ENCODING, &BTreeMap::new())?;
                self.channels.insert(key.to_owned(), id);
                id
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time,
            publish_time: stamp_of(payload).unwrap_or(log_time),
        };
        self.writer.write_to_known_channel(&header, payload)?;
        for d in self.deriver.derive(key, payload) {
            let channel = match self.derived_channels.get(&d.topic) {
                Some(&id) => id,
                None => {
                    let schema = match self.schemas.get(d.schema) {
                        Some(&id) => id,
                        None => {
                            let text = foxglove::schema(d.schema).unwrap_or("{}");
                            let id = self.writer.add_schema(
                                d.schema,
                                foxglove::SCHEMA_ENCODING,
                                text.as_bytes(),
                            )?;
                            self.schemas.insert(d.schema, id);
                            id
                        }
                    };
                    let id = self.writer.add_channel(
                        schema,
                        &d.topic,
                        foxglove::JSON_ENCODING,
                        &BTreeMap::new(),
                    )?;
                    self.derived_channels.insert(d.topic.clone(), id);
                    id
                }
            };
            self.sequence = self.sequence.wrapping_add(1);
            let header = MessageHeader {
                channel_id: channel,
                sequence: self.sequence,
                log_time,
                publish_time: log_time,
            };
            self.writer.write_to_known_channel(&header, &d.json)?;
        }
        Ok(())
    }
}

/// What the subscriber hands the writer thread.
enum Job {
    Message {
        key: String,
        payload: Vec<u8>,
        log_time: u64,
    },
    Finish,
}

/// A recorder attached to a swarm; [`Recorder::finish`] closes the file.
///
/// The subscriber only stamps and queues each message; a thread of the recorder's own
/// writes, compresses and derives, so recording adds no work to Zenoh's receive path.
pub struct Recorder {
    path: PathBuf,
    jobs: mpsc::Sender<Job>,
    written: Arc<AtomicU64>,
    thread: std::thread::JoinHandle<State>,
    subscriber: zenoh::pubsub::Subscriber<()>,
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordingSummary {
    /// hcswarm's messages per channel (key).
    pub channels: BTreeMap<String, u64>,
    /// hcswarm's messages in all.
    pub messages: u64,
    /// Messages per derived channel ([`foxglove`]), with its schema name.
    pub derived: BTreeMap<String, (String, u64)>,
    /// Log times of the first and last message, ns since the Unix epoch.
    pub start_ns: u64,
    pub end_ns: u64,
}

impl Recorder {
    /// Starts recording every message of swarm `swarm` that `session` receives into `path`.
    pub fn start(session: &zenoh::Session, swarm: &str, path: &Path) -> Result<Self, RecordError> {
        let keys =
            hcswarm_core::SwarmKeys::new(swarm).map_err(|e| RecordError::Config(e.to_string()))?;
        let io = |source| RecordError::Io {
            path: path.to_owned(),
            source,
        };
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io)?;
        }
        let file = std::fs::File::create(path).map_err(io)?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("hcswarm")
            .create(BufWriter::new(file))
            .map_err(|source| RecordError::Mcap {
                path: path.to_owned(),
                source,
            })?;
        let mut state = State {
            writer,
            channels: HashMap::new(),
            sequence: 0,
            error: None,
            deriver: foxglove::Deriver::default(),
            derived_channels: HashMap::new(),
            schemas: HashMap::new(),
        };
        let (jobs, queue) = mpsc::channel::<Job>();
        let written = Arc::new(AtomicU64::new(0));
        let count = written.clone();
        let thread = std::thread::Builder::new()
            .name("hcswarm-recorder".into())
            .spawn(move || {
                while let Ok(Job::Message {
                    key,
                    payload,
                    log_time,
                }) = queue.recv()
                {
                    if state.error.is_some() {
                        continue;
                    }
                    match state.write(&key, &payload, log_time) {
                        Ok(()) => {
                            count.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => state.error = Some(e.to_string()),
                    }
                }
                state
            })
            .map_err(io)?;
        let sender = jobs.clone();
        let subscriber = session
            .declare_subscriber(format!(
                "{}/{}/**",
                hcswarm_core::keys::KEY_ROOT,
                keys.swarm()
            ))
            .callback(move |sample| {
                let job = Job::Message {
                    key: sample.key_expr().as_str().to_owned(),
                    payload: sample.payload().to_bytes().into_owned(),
                    log_time: now_ns(),
                };
                let _ = sender.send(job);
            })
            .wait()
            .map_err(|e| RecordError::Zenoh(e.to_string()))?;
        Ok(Self {
            path: path.to_owned(),
            jobs,
            written,
            thread,
            subscriber,
        })
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Stops recording, writes what is queued and the summary; the first write error, if
    /// any, fails it.
    pub fn finish(self) -> Result<RecordingSummary, RecordError> {
        let _ = self.subscriber.undeclare().wait();
        let _ = self.jobs.send(Job::Finish);
        let state = self.thread.join().map_err(|_| {
            RecordError::Config(format!(
                "{}: the recorder's writer panicked",
                self.path.display()
            ))
        })?;
        let State {
            mut writer, error, ..
        } = state;
        writer.finish().map_err(|source| RecordError::Mcap {
            path: self.path.clone(),
            source,
        })?;
        drop(writer);
        if let Some(e) = error {
            return Err(RecordError::Config(format!(
                "{}: a message could not be written: {e}",
                self.path.display()
            )));
        }
        summarize(&self.path)
    }
}

pub(crate) fn read(path: &Path) -> Result<Vec<u8>, RecordError> {
    std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Every message of the recording in `bytes` (read from `path`), checked to the end: a
/// truncated or corrupt file is an error naming it.
pub(crate) fn messages<'a>(
    path: &Path,
    bytes: &'a [u8],
) -> Result<Vec<mcap::Message<'a>>, RecordError> {
    let mcap = |source| RecordError::Mcap {
        path: path.to_owned(),
        source,
    };
    mcap::MessageStream::new(bytes)
        .map_err(mcap)?
        .map(|m| m.map_err(mcap))
        .collect()
}

/// Reads `path` whole and counts its messages per channel; a truncated or corrupt file is
/// an error naming it.
pub fn summarize(path: &Path) -> Result<RecordingSummary, RecordError> {
    let bytes = read(path)?;
    let mut summary = RecordingSummary::default();
    for message in messages(path, &bytes)? {
        if message.channel.message_encoding != MESSAGE_ENCODING {
            let schema = message
                .channel
                .schema
                .as_ref()
                .map_or_else(String::new, |s| s.name.clone());
            summary
                .derived
                .entry(message.channel.topic.clone())
                .or_insert((schema, 0))
                .1 += 1;
            continue;
        }
        *summary
            .channels
            .entry(message.channel.topic.clone())
            .or_default() += 1;
        if summary.messages == 0 {
            summary.start_ns = message.log_time;
        }
        summary.messages += 1;
        summary.start_ns = summary.start_ns.min(message.log_time);
        summary.end_ns = summary.end_ns.max(message.log_time);
    }
    Ok(summary)
}

/// Publishes the recording at `path` on `session` with its timing (divided by `speed`), key
/// for key and byte for byte, in recorded order; returns the messages published. With
/// `swarm`, every key moves to that swarm (`hcswarm/<recorded>/...` becomes
/// `hcswarm/<swarm>/...`), so a replay can run beside the live swarm it was recorded from.
/// The whole file is checked before anything is published.
pub fn replay(
    session: &zenoh::Session,
    path: &Path,
    speed: f64,
    swarm: Option<&str>,
) -> Result<u64, RecordError> {
    if let Some(s) = swarm {
        hcswarm_core::check_chunk("swarm name", s)
            .map_err(|e| RecordError::Config(e.to_string()))?;
    }
    if !(speed.is_finite() && speed > 0.0) {
        return Err(RecordError::Config(format!(
            "speed {speed} is not a positive number"
        )));
    }
    let bytes = read(path)?;
    let recorded = messages(path, &bytes)?;
    let started = Instant::now();
    let mut first: Option<u64> = None;
    let mut published = 0;
    for message in recorded
        .into_iter()
        .filter(|m| m.channel.message_encoding == MESSAGE_ENCODING)
    {
        let t0 = *first.get_or_insert(message.log_time);
        let due = Duration::from_nanos(((message.log_time - t0) as f64 / speed) as u64);
        if let Some(wait) = due.checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        let key = match swarm {
            Some(swarm) => moved_to(&message.channel.topic, swarm),
            None => message.channel.topic.clone(),
        };
        session
            .put(key, message.data.to_vec())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| RecordError::Zenoh(e.to_string()))?;
        published += 1;
    }
    Ok(published)
}

/// `hcswarm/<any>/rest` as `hcswarm/<swarm>/rest`; other keys unchanged.
fn moved_to(key: &str, swarm: &str) -> String {
    let root = hcswarm_core::keys::KEY_ROOT;
    match key
        .strip_prefix(root)
        .and_then(|k| k.strip_prefix('/'))
        .and_then(|rest| rest.split_once('/'))
    {
        Some((_, rest)) => format!("{root}/{swarm}/{rest}"),
        None => key.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_replay_moves_keys_to_another_swarm() {
        assert_eq!(
            super::moved_to("hcswarm/lab/robot/r0/obs", "copy"),
            "hcswarm/copy/robot/r0/obs"
        );
        assert_eq!(super::moved_to("other/key", "copy"), "other/key");
    }
}
