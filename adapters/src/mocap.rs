//! Poses from a motion-capture system, as its bridge publishes them on
//! `hcswarm/<swarm>/mocap/<body>/pose` ([`PoseMsg`]): any capture system works whose bridge
//! publishes that (OptiTrack through NatNet or its Zenoh bridge, Vicon and NOKOV through
//! VRPN), one message per rigid body and frame, in the arena frame (origin at the arena
//! centre, x east, heading counter-clockwise from x, metres and radians).
//!
//! [`PoseBoard`] keeps, per body, the newest pose, the motion estimated from pose
//! differences ([`VelocityEstimator`], the rule tasks v2 trains with) and how old the pose
//! is **by this host's monotonic clock**. The sender's stamp orders a body's poses and
//! spaces them for the velocity estimate; it never decides freshness alone, so clock skew
//! between the capture host and this one neither stretches nor shrinks the pose timeout.
//!
//! # The stamp rules ([`TrackTable::offer`])
//!
//! For each body the table keeps an *anchor*: the smallest `arrival - stamp` seen (arrival on
//! this host's monotonic clock, stamp on the sender's), which is the clock offset plus the
//! fastest delivery. A pose's *lateness* is how much later than that it arrived; its age at
//! any moment is the time since it arrived plus its lateness. Then, per message:
//!
//! 1. a pose that is not finite or whose rotation is off unit length is refused (`invalid`);
//! 2. a body's first poses are held until [`CONFIRMATIONS`] consecutive ones agree on the
//!    offset (within the future tolerance): no single message can set the anchor
//!    (`unconfirmed`);
//! 3. a stamp ahead of the anchor by more than the future tolerance is refused (`future`);
//!    the anchor moves to such stamps (a capture clock stepped forward) only once the track
//!    is lost (no pose accepted for the pose timeout) and [`CONFIRMATIONS`] consecutive
//!    future-stamped poses agree with each other, so no future-stamped message, nor a
//!    stream of them beside the real one, makes later real poses look late;
//! 4. a stamp at or before the body's newest accepted one is refused (`backwards`:
//!    duplicates and reordered poses);
//! 5. a pose later than the pose timeout is refused (`late`): it is no fix;
//! 6. otherwise it is accepted and becomes the body's newest pose.
//!
//! The anchor may rise by [`CLOCK_DRIFT_ALLOWANCE`] of the elapsed time (clock drift
//! between the hosts), never faster: a capture clock stepped back by `d` makes its poses look
//! `d` late (older, so robots keep more distance, or stop beyond the timeout) until the
//! allowance has absorbed it, and never makes a late pose look fresh.
//!
//! Rigid bodies map to robot ids by configuration ([`BodyMap`]); malformed messages are
//! dropped and counted.

use crate::AdapterError;
use hcswarm_core::{PoseExt, PoseMsg, SwarmKeys, VelocityEstimator, WIRE_VERSION, WireMessage};
use hcswarm_task::Tracked;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::pubsub::Subscriber;

/// The body id of Predator-Prey's prey.
pub const PREY_BODY: &str = "prey";

/// Consecutive poses of a body that must agree on their clock offset before the offset is
/// trusted, at the start of a track and to move it forward.
pub const CONFIRMATIONS: usize = 3;

/// How fast a body's clock anchor may rise: 1 ms per second, ten times the drift of an
/// ordinary crystal clock.
pub const CLOCK_DRIFT_ALLOWANCE: f64 = 1e-3;

/// Which tracked rigid body is which robot. A body not named is its own robot id.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct BodyMap(pub BTreeMap<String, String>);

impl BodyMap {
    /// The robot (or `prey`) tracked as `body`.
    pub fn robot_of<'a>(&'a self, body: &'a str) -> &'a str {
        self.0.get(body).map_or(body, String::as_str)
    }
}

/// How poses are judged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FreshnessRules {
    /// A pose older than this (since it arrived, plus its lateness) is no fix.
    pub pose_timeout: Duration,
    /// How far a stamp may run ahead of its body's anchor (delivery jitter) before it
    /// counts as future-stamped.
    pub future_tolerance: Duration,
}

impl FreshnessRules {
    /// The defaults for a control period: a timeout of three periods, a tolerance of 20 ms.
    pub fn for_period(period: Duration) -> Self {
        Self {
            pose_timeout: period * 3,
            future_tolerance: Duration::from_millis(20),
        }
    }
}

/// What became of one pose message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    Accepted,
    /// Held until the body's clock offset is confirmed (rule 2).
    Unconfirmed,
    /// Not finite, or a rotation off unit length.
    Invalid,
    Future,
    Backwards,
    Late,
}

/// Counts of pose messages by what became of them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoseCounts {
    pub accepted: u64,
    pub unconfirmed: u64,
    /// Not a `PoseMsg` of this wire version.
    pub malformed: u64,
    pub invalid: u64,
    pub future: u64,
    pub backwards: u64,
    pub late: u64,
    /// Times a body's clock anchor moved forward on confirmed future stamps.
    pub reanchored: u64,
}

impl PoseCounts {
    /// Messages refused: malformed, invalid, future-stamped, backwards and late.
    pub fn refused(&self) -> u64 {
        self.malformed + self.invalid + self.future + self.backwards + self.late
    }
}

/// One tracked body, as of a moment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Track {
    pub tracked: Tracked,
    /// How old the pose is by this host's clock: time since it arrived plus its lateness.
    pub age: Duration,
    /// The sender's stamp of the pose, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
}

/// The offset `arrival - stamp` in nanoseconds (this host's monotonic clock against the
/// sender's epoch clock), and the arrival it was taken at.
#[derive(Clone, Copy, Debug)]
struct Anchor {
    offset: i128,
    at: i128,
}

#[derive(Clone, Copy, Debug)]
struct Newest {
    tracked: Tracked,
    stamp_ns: u64,
    arrival: i128,
    lateness: i128,
}

struct Body {
    estimator: VelocityEstimator,
    anchor: Option<Anchor>,
    /// Consecutive poses refused for their offset (or held before the first anchor) that
    /// agree with each other: `(offset, stamp, arrival)`.
    run: Vec<(i128, u64, i128)>,
    newest: Option<Newest>,
}

/// The stamp rules over every body, on an explicit clock: arrivals and queries are
/// nanoseconds of this host's monotonic clock. [`PoseBoard`] feeds it from Zenoh.
pub struct TrackTable {
    rules: FreshnessRules,
    bodies: HashMap<String, Body>,
    counts: PoseCounts,
}

impl TrackTable {
    pub fn new(rules: FreshnessRules) -> Self {
        Self {
            rules,
            bodies: HashMap::new(),
            counts: PoseCounts::default(),
        }
    }

    /// Judges a pose of `body` stamped `stamp_ns` by its sender that arrived at `arrival_ns`
    /// (this host's monotonic clock); see the module docs for the rules.
    pub fn offer(
        &mut self,
        body: &str,
        pose: hcswarm_core::Pose2,
        stamp_ns: u64,
        arrival_ns: u64,
    ) -> Verdict {
        let verdict = self.judge(body, pose, stamp_ns, arrival_ns);
        let c = &mut self.counts;
        *match verdict {
            Verdict::Accepted => &mut c.accepted,
            Verdict::Unconfirmed => &mut c.unconfirmed,
            Verdict::Invalid => &mut c.invalid,
            Verdict::Future => &mut c.future,
            Verdict::Backwards => &mut c.backwards,
            Verdict::Late => &mut c.late,
        } += 1;
        verdict
    }

    fn judge(
        &mut self,
        body: &str,
        pose: hcswarm_core::Pose2,
        stamp_ns: u64,
        arrival_ns: u64,
    ) -> Verdict {
        if !pose.is_valid() {
            return Verdict::Invalid;
        }
        let timeout = self.rules.pose_timeout.as_nanos() as i128;
        let tolerance = self.rules.future_tolerance.as_nanos() as i128;
        let arrival = arrival_ns as i128;
        let offset = arrival - stamp_ns as i128;
        let b = self.bodies.entry(body.to_owned()).or_insert_with(|| Body {
            estimator: VelocityEstimator::new(self.rules.pose_timeout.as_secs_f64()),
            anchor: None,
            run: Vec::with_capacity(CONFIRMATIONS),
            newest: None,
        });
        // A run of poses that agree on their offset, in order, before it sets the anchor.
        let extend_run = |b: &mut Body| -> bool {
            let agrees = b
                .run
                .first()
                .is_some_and(|&(o, _, _)| (offset - o).abs() <= tolerance)
                && b.run.last().is_some_and(|&(_, s, _)| stamp_ns > s);
            if !agrees {
                b.run.clear();
            }
            if b.run.len() == CONFIRMATIONS {
                b.run.remove(0);
            }
            b.run.push((offset, stamp_ns, arrival));
            b.run.len() >= CONFIRMATIONS
        };
        // A full run of agreeing poses becomes the anchor: the least offset of the run.
        let anchor_on_run = |b: &mut Body| -> i128 {
            let least = b.run.iter().map(|r| r.0).min().expect("a full run");
            b.anchor = Some(Anchor {
                offset: least,
                at: arrival,
            });
            b.run.clear();
            offset - least
        };
        let lateness = match b.anchor {
            None => {
                if !extend_run(b) {
                    return Verdict::Unconfirmed;
                }
                anchor_on_run(b)
            }
            Some(anchor) => {
                let drift = ((arrival - anchor.at).max(0) as f64 * CLOCK_DRIFT_ALLOWANCE) as i128;
                let expected = anchor.offset + drift;
                let lateness = offset - expected;
                if lateness < -tolerance {
                    let lost = b.newest.is_none_or(|n| arrival - n.arrival > timeout);
                    if !(extend_run(b) && lost) {
                        return Verdict::Future;
                    }
                    self.counts.reanchored += 1;
                    anchor_on_run(b)
                } else {
                    b.run.clear();
                    if b.newest.is_some_and(|n| stamp_ns <= n.stamp_ns) {
                        return Verdict::Backwards;
                    }
                    if lateness > timeout {
                        return Verdict::Late;
                    }
                    b.anchor = Some(Anchor {
                        offset: expected.min(offset),
                        at: arrival,
                    });
                    lateness.max(0)
                }
            }
        };
        let motion = b.estimator.update(pose, stamp_ns as f64 * 1e-9);
        b.newest = Some(Newest {
            tracked: Tracked { pose, motion },
            stamp_ns,
            arrival,
            lateness,
        });
        Verdict::Accepted
    }

    /// Every body with an accepted pose, with its age at `now_ns` (this host's monotonic
    /// clock), stale ones included.
    pub fn tracks(&self, now_ns: u64) -> impl Iterator<Item = (&str, Track)> + '_ {
        self.bodies.iter().filter_map(move |(id, b)| {
            let n = b.newest?;
            let age = (now_ns as i128 - n.arrival).max(0) + n.lateness;
            Some((
                id.as_str(),
                Track {
                    tracked: n.tracked,
                    age: Duration::from_nanos(age.min(u64::MAX as i128) as u64),
                    stamp_ns: n.stamp_ns,
                },
            ))
        })
    }

    /// What became of the messages so far.
    pub fn counts(&self) -> PoseCounts {
        self.counts
    }

    pub fn rules(&self) -> FreshnessRules {
        self.rules
    }
}

/// The poses of every tracked body of a swarm, judged as they arrive.
pub struct PoseBoard {
    table: Arc<Mutex<TrackTable>>,
    epoch: Instant,
    _subscriber: Subscriber<()>,
}

impl PoseBoard {
    /// Subscribes to every pose of `swarm`, judging each by `rules`.
    pub fn new(
        session: &zenoh::Session,
        swarm: &str,
        bodies: BodyMap,
        rules: FreshnessRules,
    ) -> Result<Self, AdapterError> {
        let keys = SwarmKeys::new(swarm)?;
        let table = Arc::new(Mutex::new(TrackTable::new(rules)));
        let epoch = Instant::now();
        let t = table.clone();
        let subscriber = session
            .declare_subscriber(keys.all_mocap_poses())
            .callback(move |sample| {
                // The arrival, before anything else: decoding time is not the sender's.
                let arrival = epoch.elapsed().as_nanos() as u64;
                let msg = PoseMsg::from_bytes(&sample.payload().to_bytes());
                let mut table = t.lock().expect("pose board lock");
                match msg {
                    Ok(m) if m.wire == WIRE_VERSION => {
                        let id = bodies.robot_of(&m.body).to_owned();
                        table.offer(&id, m.pose, m.stamp_ns, arrival);
                    }
                    _ => table.counts.malformed += 1,
                }
            })
            .wait()
            .map_err(|e| AdapterError::Zenoh(e.to_string()))?;
        Ok(Self {
            table,
            epoch,
            _subscriber: subscriber,
        })
    }

    /// Every tracked body with its age now, stale ones included.
    pub fn tracks(&self) -> HashMap<String, Track> {
        let now = self.epoch.elapsed().as_nanos() as u64;
        let table = self.table.lock().expect("pose board lock");
        table
            .tracks(now)
            .map(|(id, t)| (id.to_owned(), t))
            .collect()
    }

    /// What became of the pose messages so far.
    pub fn counts(&self) -> PoseCounts {
        self.table.lock().expect("pose board lock").counts()
    }

    /// Pose messages refused (malformed, invalid, future-stamped, backwards, late).
    pub fn dropped(&self) -> u64 {
        self.counts().refused()
    }

    pub fn rules(&self) -> FreshnessRules {
        self.table.lock().expect("pose board lock").rules()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::pose;

    const MS: u64 = 1_000_000;
    /// The capture host's clock runs this far ahead of the pretend epoch of this host's
    /// monotonic clock: the rules never see a common time base.
    const SKEW: u64 = 1_700_000_000_000 * MS;

    fn table() -> TrackTable {
        TrackTable::new(FreshnessRules {
            pose_timeout: Duration::from_millis(300),
            future_tolerance: Duration::from_millis(20),
        })
    }

    /// A capture stream at 100 Hz with 2 ms of delivery delay: frame `k` measured at
    /// `k * 10 ms` on the sender's clock (plus `skew`), arriving 2 ms later here.
    fn frame(k: u64, skew: u64) -> (u64, u64) {
        (skew + k * 10 * MS, k * 10 * MS + 2 * MS)
    }

    fn feed(t: &mut TrackTable, body: &str, ks: std::ops::Range<u64>, skew: u64) {
        for k in ks {
            let (stamp, arrival) = frame(k, skew);
            t.offer(body, pose(k as f32 * 1e-3, 0.0, 0.0), stamp, arrival);
        }
    }

    fn age_of(t: &TrackTable, body: &str, now: u64) -> Option<Duration> {
        t.tracks(now)
            .find(|(id, _)| *id == body)
            .map(|(_, tr)| tr.age)
    }

    #[test]
    fn a_track_starts_after_agreeing_poses_and_ages_by_this_hosts_clock() {
        for skew in [SKEW, 0, 5 * MS] {
            let mut t = table();
            feed(&mut t, "a", 0..CONFIRMATIONS as u64 - 1, skew);
            assert!(
                age_of(&t, "a", 30 * MS).is_none(),
                "no single pose starts a track"
            );
            feed(&mut t, "a", CONFIRMATIONS as u64 - 1..20, skew);
            assert_eq!(t.counts().unconfirmed, CONFIRMATIONS as u64 - 1);
            // The newest pose (frame 19) arrived at 192 ms: 8 ms later it is 8 ms old,
            // whatever the sender's clock says.
            assert_eq!(age_of(&t, "a", 200 * MS), Some(Duration::from_millis(8)));
            assert_eq!(age_of(&t, "a", 692 * MS), Some(Duration::from_millis(500)));
        }
    }

    #[test]
    fn one_future_stamped_pose_is_refused_and_freezes_nothing() {
        let mut t = table();
        feed(&mut t, "a", 0..10, SKEW);
        // One pose stamped an hour ahead, at a false place.
        let (_, arrival) = frame(10, SKEW);
        let spoof = t.offer("a", pose(2.0, 2.0, 0.0), SKEW + 3_600_000 * MS, arrival);
        assert_eq!(spoof, Verdict::Future);
        // The real stream goes on, accepted pose by pose, with a steady stream of poses
        // stamped an hour ahead beside it (five between real frames, all agreeing).
        for k in 10..60 {
            let (stamp, arrival) = frame(k, SKEW);
            assert_eq!(
                t.offer("a", pose(k as f32 * 1e-3, 0.0, 0.0), stamp, arrival),
                Verdict::Accepted
            );
            for j in 1..=5 {
                let at = arrival + j * MS;
                let forged = SKEW + 3_600_000 * MS + at;
                assert_eq!(
                    t.offer("a", pose(2.0, 2.0, 0.0), forged, at),
                    Verdict::Future
                );
            }
        }
        let (_, now) = frame(60, SKEW);
        let a = t.tracks(now).next().unwrap().1;
        assert!(a.tracked.pose.translation.x < 0.1);
        assert_eq!(t.counts().future, 1 + 50 * 5);
        assert_eq!(t.counts().reanchored, 0);
    }

    #[test]
    fn a_capture_clock_stepped_forward_is_followed_after_agreeing_poses() {
        let mut t = table();
        feed(&mut t, "a", 0..10, SKEW);
        // The sender's clock jumps 5 s ahead for good: refused until the track is lost
        // (frame 9 arrived at 92 ms; frame 40 is the first more than 300 ms later), then
        // followed.
        let stepped = SKEW + 5_000 * MS;
        let verdicts: Vec<Verdict> = (10..45)
            .map(|k| {
                let (stamp, arrival) = frame(k, stepped);
                t.offer("a", pose(0.0, 0.0, 0.0), stamp, arrival)
            })
            .collect();
        assert!(
            verdicts[..30].iter().all(|v| *v == Verdict::Future),
            "{verdicts:?}"
        );
        assert!(
            verdicts[30..].iter().all(|v| *v == Verdict::Accepted),
            "{verdicts:?}"
        );
        assert_eq!(t.counts().reanchored, 1);
        let (_, now) = frame(45, SKEW);
        assert_eq!(age_of(&t, "a", now), Some(Duration::from_millis(10)));
    }

    #[test]
    fn duplicates_reordered_and_late_poses_are_refused_and_counted() {
        let mut t = table();
        feed(&mut t, "a", 0..10, SKEW);
        let (stamp9, arrival9) = frame(9, SKEW);
        assert_eq!(
            t.offer("a", pose(0.0, 0.0, 0.0), stamp9, arrival9 + MS),
            Verdict::Backwards
        );
        let (stamp5, _) = frame(5, SKEW);
        assert_eq!(
            t.offer("a", pose(0.0, 0.0, 0.0), stamp5, arrival9 + 2 * MS),
            Verdict::Backwards
        );
        // Frame 10 held 400 ms in transit: older than the timeout when it comes.
        let (stamp10, arrival10) = frame(10, SKEW);
        assert_eq!(
            t.offer("a", pose(0.0, 0.0, 0.0), stamp10, arrival10 + 400 * MS),
            Verdict::Late
        );
        // Frame 11 held 100 ms: accepted, and 100 ms old on arrival.
        let (stamp11, arrival11) = frame(11, SKEW);
        let held = arrival11 + 100 * MS;
        assert_eq!(
            t.offer("a", pose(0.0, 0.0, 0.0), stamp11, held),
            Verdict::Accepted
        );
        // Less the clock-drift allowance over the 120 ms since the anchor moved.
        let age = age_of(&t, "a", held).unwrap();
        assert!(age > Duration::from_micros(99_800) && age <= Duration::from_millis(100));
        let c = t.counts();
        assert_eq!((c.backwards, c.late), (2, 1));
        // The stream carries on from there.
        feed(&mut t, "a", 12..20, SKEW);
        assert_eq!(t.counts().accepted, 10 - (CONFIRMATIONS as u64 - 1) + 1 + 8);
    }

    #[test]
    fn a_stepped_back_clock_never_makes_late_poses_look_fresh() {
        let mut t = table();
        feed(&mut t, "a", 0..10, SKEW);
        // The sender's clock steps back 1 s: its poses look 1 s late and are refused, however
        // many agree; the newest accepted one keeps ageing.
        let back = SKEW - 1_000 * MS;
        for k in 110..120 {
            let (stamp, arrival) = frame(k, back);
            assert_eq!(
                t.offer("a", pose(0.0, 0.0, 0.0), stamp, arrival),
                Verdict::Late
            );
        }
        let (_, now) = frame(120, SKEW);
        assert!(age_of(&t, "a", now).unwrap() > Duration::from_secs(1));
    }

    #[test]
    fn invalid_poses_are_refused_whole() {
        let mut t = table();
        feed(&mut t, "a", 0..10, SKEW);
        let (stamp, arrival) = frame(10, SKEW);
        let mut stretched = pose(0.5, 0.0, 0.0);
        stretched.rotation = hcswarm_core::UnitComplex::from_cos_sin_unchecked(0.9, 0.9);
        let mut half_nan = pose(0.5, 0.0, 0.0);
        half_nan.translation.y = f32::NAN;
        for bad in [stretched, half_nan] {
            assert_eq!(t.offer("a", bad, stamp, arrival), Verdict::Invalid);
        }
        assert_eq!(t.counts().invalid, 2);
        let newest = t.tracks(arrival).next().unwrap().1;
        assert!(newest.tracked.pose.is_valid());
        assert_eq!(
            t.offer("a", pose(0.5, 0.0, 0.0), stamp, arrival),
            Verdict::Accepted
        );
    }
}
