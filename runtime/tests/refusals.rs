//! The runtime refuses, through real Zenoh sessions on loopback, what it must not drive on:
//! a hostile peer answers every observation with an action holding a NaN, and the robot's
//! adapter hands in percepts with a NaN neighbour velocity. Every wheel command is a stop.

use hcswarm_adapters::{AdapterError, RobotAdapter, Sensed};
use hcswarm_core::{
    ActionMsg, NeighbourPercept, ObservationMsg, Percept, RobotTopic, SwarmKeys, Task, Vec2,
    WIRE_VERSION, WheelSpeeds, WireMessage, pose,
};
use hcswarm_runtime::{Runtime, RuntimeConfig};
use hcswarm_task::TaskConfig;
use hcswarm_transport::loopback::{open_hub, peer_of};
use hcswarm_transport::now_ns;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

const SWARM: &str = "refuse";
const GOOD_TICKS: u64 = 10;
const BAD_PERCEPTS: u64 = 5;

/// A robot on its own clock whose percepts turn bad after `GOOD_TICKS`; it records every
/// wheel command and stops the run after the bad ones.
struct Robot {
    seq: u64,
    wheels: Arc<Mutex<Vec<WheelSpeeds>>>,
    done: Arc<AtomicBool>,
}

impl RobotAdapter for Robot {
    fn sense(&mut self, _timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        std::thread::sleep(Duration::from_millis(20));
        self.seq += 1;
        if self.seq > GOOD_TICKS + BAD_PERCEPTS {
            self.done.store(true, Ordering::Relaxed);
        }
        let mut neighbour = NeighbourPercept {
            pose: pose(0.5, 0.0, 0.0),
            velocity: Vec2::zeros(),
        };
        if self.seq > GOOD_TICKS {
            neighbour.velocity.y = f32::NAN;
        }
        Ok(Some(Sensed {
            percept: Percept {
                pose: pose(0.0, 0.0, 0.0),
                neighbours: vec![neighbour],
                ..Percept::default()
            },
            episode: 1,
            seq: self.seq,
            stamp_ns: now_ns(),
            ..Sensed::default()
        }))
    }

    fn actuate(&mut self, _sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError> {
        self.wheels.lock().unwrap().push(wheels);
        Ok(())
    }

    fn stop(&mut self) {
        self.wheels.lock().unwrap().push(WheelSpeeds::STOP);
    }
}

#[test]
fn nan_actions_and_nan_percepts_are_refused_whole_and_the_robot_stops() {
    let (hub, hub_endpoint) = open_hub(false).unwrap();
    let keys = SwarmKeys::new(SWARM).unwrap();
    // The hostile "policy server": an action with one NaN component for every observation.
    let action_key = keys.robot("robot-0", RobotTopic::Action).unwrap();
    let responder = hub.clone();
    let _hostile = hub
        .declare_subscriber(keys.robot("robot-0", RobotTopic::Obs).unwrap())
        .callback(move |sample| {
            let Ok(obs) = ObservationMsg::from_bytes(&sample.payload().to_bytes()) else {
                return;
            };
            let action = ActionMsg {
                wire: WIRE_VERSION,
                robot: obs.robot,
                episode: obs.episode,
                seq: obs.seq,
                stamp_ns: now_ns(),
                bundle: "hostile".into(),
                bundle_version: "1".into(),
                action: [f32::NAN, 0.5],
                classes: vec![],
            };
            let _ = responder.put(&action_key, action.to_bytes()).wait();
        })
        .wait()
        .unwrap();

    let zenoh = peer_of(&hub_endpoint);
    let config = RuntimeConfig::new(
        SWARM,
        "robot-0",
        TaskConfig::new(Task::Rendezvous, 3),
        zenoh,
    );
    let mut runtime = Runtime::connect(config).unwrap();
    let wheels = Arc::new(Mutex::new(Vec::new()));
    let done = Arc::new(AtomicBool::new(false));
    let mut robot = Robot {
        seq: 0,
        wheels: wheels.clone(),
        done: done.clone(),
    };
    let report = runtime.run(&mut robot, &done).unwrap();

    assert_eq!(report.refused_percepts, BAD_PERCEPTS, "{report:?}");
    // Every good tick got a NaN action (or, on a slow tick, none in time): all refused.
    assert!(
        report.refused_actions >= 1 && report.refused_actions <= GOOD_TICKS,
        "{report:?}"
    );
    assert_eq!(report.ticks, GOOD_TICKS + BAD_PERCEPTS, "{report:?}");
    assert_eq!(report.stopped_ticks, report.ticks, "{report:?}");
    let wheels = wheels.lock().unwrap();
    assert!(!wheels.is_empty());
    assert!(
        wheels.iter().all(|w| *w == WheelSpeeds::STOP),
        "drove on a refused value: {wheels:?}"
    );
}
