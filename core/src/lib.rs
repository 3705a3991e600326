//! hcswarm's shared contracts; no I/O.
//!
//! - [`Point`], [`Vec2`], [`Pose2`]: nalgebra's planar types; [`Obstacle`].
//! - [`Calibration`], [`WheelSpeeds`], [`Twist`]: E-puck2 differential-drive kinematics.
//! - [`Percept`] and [`encode_observation`]: the one observation encoder, layout
//!   [`OBSERVATION_LAYOUT_VERSION`], its inverse [`decode_observation`], and
//!   [`encode_global_state`] for the critic.
//! - [`finite_difference`] and [`VelocityEstimator`]: velocities from measured poses.
//! - [`ObservationHistory`]: the history rule of consensus models, shared by trainer and server.
//! - [`ObservationMsg`], [`ActionMsg`] and the other [`WireMessage`]s, and [`SwarmKeys`].
//!
//! ```
//! use hcswarm_core::{Calibration, EncoderConfig, Percept, Task, encode_observation_vec};
//!
//! let config = EncoderConfig::new(0.8, 1.0, &Calibration::E_PUCK2);
//! let obs = encode_observation_vec(Task::Rendezvous, &config, &Percept::default());
//! assert_eq!(obs.len(), hcswarm_core::RENDEZVOUS_OBSERVATION_SIZE);
//! ```

pub mod geometry;
pub mod history;
pub mod keys;
pub mod kinematics;
pub mod messages;
pub mod observation;
pub mod percept;
pub mod task;
pub mod velocity;

pub use geometry::{
    Isometry2, Obstacle, Point, Point2, Pose2, PoseExt, ROTATION_TOLERANCE, UnitComplex, Vec2,
    Vector2, centroid, is_finite, pose, unit_vector,
};
pub use history::ObservationHistory;
pub use keys::{InvalidChunk, RobotTopic, SwarmKeys, check_chunk};
pub use kinematics::{
    Calibration, DEFAULT_PROJECTION_DISTANCE_M, Twist, WheelSpeeds, action_to_twist,
    planar_to_twist, twist_to_planar,
};
pub use messages::{
    ActionMsg, EpisodeMsg, ObservationMsg, PerceptMsg, PoseMsg, RobotMode, SCENE_PERIOD_TICKS,
    SceneMsg, SimStateMsg, StageLatency, StatusMsg, WIRE_VERSION, WheelCommandMsg, WireError,
    WireMessage,
};
pub use observation::{
    COMMON_OBSERVATION_SIZE, EncoderConfig, GlobalRobot, K_NEIGHBOURS, K_OBSTACLES,
    NAVIGATION_OBSERVATION_SIZE, OBSERVATION_LAYOUT_VERSION, ObservationSizeMismatch,
    ObservationView, PREDATOR_PREY_OBSERVATION_SIZE, RENDEZVOUS_OBSERVATION_SIZE, SeenTarget,
    SeenTrack, decode_observation, encode_global_state, encode_observation, encode_observation_vec,
    global_state_size, observation_size,
};
pub use percept::{NeighbourPercept, ObstaclePercept, Percept, TargetPercept, TrackPercept};
pub use task::{Task, UnknownTask};
pub use velocity::{Motion, VelocityEstimator, finite_difference};
