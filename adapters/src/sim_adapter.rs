//! A robot of the simulator node, reached over Zenoh: percepts from
//! `hcswarm/<swarm>/robot/<id>/percept`, wheel commands to `.../wheels`.

use crate::{AdapterError, RobotAdapter, Sensed};
use hcswarm_core::{
    PerceptMsg, RobotTopic, SwarmKeys, WIRE_VERSION, WheelCommandMsg, WheelSpeeds, WireMessage,
};
use hcswarm_transport::now_ns;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Duration;
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};

/// One simulated robot.
pub struct SimAdapter {
    robot: String,
    percepts: mpsc::Receiver<PerceptMsg>,
    wheels: Publisher<'static>,
    dropped: Arc<AtomicU64>,
    waker: Arc<std::sync::OnceLock<crate::Waker>>,
    _subscriber: Subscriber<()>,
}

impl SimAdapter {
    /// Subscribes to `robot`'s percepts on `session`; the simulator node starts once every
    /// robot's adapter listens.
    pub fn new(session: &zenoh::Session, swarm: &str, robot: &str) -> Result<Self, AdapterError> {
        Self::with_express(session, swarm, robot, true)
    }

    /// As [`SimAdapter::new`], its wheel commands express or batched (a fleet of many robots
    /// on one session: [`hcswarm_transport::express_for`]).
    pub fn with_express(
        session: &zenoh::Session,
        swarm: &str,
        robot: &str,
        express: bool,
    ) -> Result<Self, AdapterError> {
        let keys = SwarmKeys::new(swarm)?;
        let key = |topic| keys.robot(robot, topic).map_err(AdapterError::from);
        let zenoh = |e: zenoh::Error| AdapterError::Zenoh(e.to_string());
        let wheels = session
            .declare_publisher(key(RobotTopic::Wheels)?)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .express(express)
            .wait()
            .map_err(zenoh)?;
        let (tx, percepts) = mpsc::channel();
        let dropped = Arc::new(AtomicU64::new(0));
        let counter = dropped.clone();
        let me = robot.to_owned();
        let waker = Arc::new(std::sync::OnceLock::<crate::Waker>::new());
        let wake = waker.clone();
        let subscriber = session
            .declare_subscriber(key(RobotTopic::Percept)?)
            .callback(
                move |sample| match PerceptMsg::from_bytes(&sample.payload().to_bytes()) {
                    Ok(msg) if msg.robot == me => {
                        let _ = tx.send(msg);
                        if let Some(wake) = wake.get() {
                            wake();
                        }
                    }
                    _ => {
                        counter.fetch_add(1, Ordering::Relaxed);
                    }
                },
            )
            .wait()
            .map_err(zenoh)?;
        Ok(Self {
            robot: robot.to_owned(),
            percepts,
            wheels,
            dropped,
            waker,
            _subscriber: subscriber,
        })
    }
}

impl RobotAdapter for SimAdapter {
    fn sense(&mut self, timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        let mut msg = match self.percepts.recv_timeout(timeout) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => return Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(AdapterError::LinkLost("zenoh session closed".into()));
            }
        };
        // Behind: act on the newest percept only.
        while let Ok(newer) = self.percepts.try_recv() {
            msg = newer;
        }
        Ok(Some(Sensed {
            percept: msg.percept,
            episode: msg.episode,
            seq: msg.seq,
            stamp_ns: msg.stamp_ns,
            ..Sensed::default()
        }))
    }

    fn actuate(&mut self, sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError> {
        let msg = WheelCommandMsg {
            wire: WIRE_VERSION,
            robot: self.robot.clone(),
            episode: sensed.episode,
            seq: sensed.seq,
            stamp_ns: now_ns(),
            wheels,
        };
        self.wheels
            .put(msg.to_bytes())
            .wait()
            .map_err(|e| AdapterError::LinkLost(e.to_string()))
    }

    fn stop(&mut self) {
        // Nothing to send: the node holds a robot still on any tick it has no command for.
    }

    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn set_waker(&mut self, waker: crate::Waker) -> bool {
        self.waker.set(waker).is_ok()
    }
}
