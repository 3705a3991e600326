//! Zenoh key expressions, all rooted at `hcswarm/<swarm>/`.
//!
//! | key | payload |
//! |---|---|
//! | `hcswarm/<swarm>/robot/<id>/obs` | [`crate::ObservationMsg`] |
//! | `hcswarm/<swarm>/robot/<id>/action` | [`crate::ActionMsg`] |
//! | `hcswarm/<swarm>/robot/<id>/wheels` | [`crate::WheelCommandMsg`] |
//! | `hcswarm/<swarm>/robot/<id>/percept` | [`crate::PerceptMsg`] |
//! | `hcswarm/<swarm>/robot/<id>/status` | [`crate::StatusMsg`] |
//! | `hcswarm/<swarm>/sim/{state,scene,episode}` | simulator node: [`crate::SimStateMsg`], [`crate::SceneMsg`], [`crate::EpisodeMsg`] |
//! | `hcswarm/<swarm>/mocap/<id>/pose` | motion-capture bridge |

use std::fmt;

/// First chunk of every key.
pub const KEY_ROOT: &str = "hcswarm";

/// A swarm name or robot id that cannot be one chunk of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} {value:?} is not a valid key chunk: use 1-64 letters, digits, '-', '_' or '.'")]
pub struct InvalidChunk {
    pub what: &'static str,
    pub value: String,
}

/// Checks that `value` can be one chunk of a key expression (and a file-name component):
/// 1-64 letters, digits, `-`, `_` or `.`, and not `.` or `..`.
pub fn check_chunk(what: &'static str, value: &str) -> Result<(), InvalidChunk> {
    let ok = !value.is_empty()
        && value != "."
        && value != ".."
        && value.len() <= 64
        && value
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'));
    if ok {
        Ok(())
    } else {
        Err(InvalidChunk {
            what,
            value: value.to_owned(),
        })
    }
}

/// The per-robot topics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RobotTopic {
    Obs,
    Action,
    Wheels,
    Percept,
    Status,
}

impl RobotTopic {
    pub fn as_str(self) -> &'static str {
        match self {
            RobotTopic::Obs => "obs",
            RobotTopic::Action => "action",
            RobotTopic::Wheels => "wheels",
            RobotTopic::Percept => "percept",
            RobotTopic::Status => "status",
        }
    }
}

impl fmt::Display for RobotTopic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Key expressions of one swarm.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SwarmKeys {
    swarm: String,
}

impl SwarmKeys {
    /// Keys for `swarm`, which must be a valid chunk.
    pub fn new(swarm: &str) -> Result<Self, InvalidChunk> {
        check_chunk("swarm name", swarm)?;
        Ok(Self {
            swarm: swarm.to_owned(),
        })
    }

    pub fn swarm(&self) -> &str {
        &self.swarm
    }

    /// `hcswarm/<swarm>/robot/<id>/<topic>`.
    pub fn robot(&self, robot_id: &str, topic: RobotTopic) -> Result<String, InvalidChunk> {
        check_chunk("robot id", robot_id)?;
        Ok(format!(
            "{KEY_ROOT}/{}/robot/{robot_id}/{topic}",
            self.swarm
        ))
    }

    /// `hcswarm/<swarm>/robot/*/<topic>`: that topic of every robot.
    pub fn all_robots(&self, topic: RobotTopic) -> String {
        format!("{KEY_ROOT}/{}/robot/*/{topic}", self.swarm)
    }

    /// `hcswarm/<swarm>/sim/<name>`.
    pub fn sim(&self, name: &str) -> Result<String, InvalidChunk> {
        check_chunk("simulator topic", name)?;
        Ok(format!("{KEY_ROOT}/{}/sim/{name}", self.swarm))
    }

    /// `hcswarm/<swarm>/mocap/<id>/pose`.
    pub fn mocap_pose(&self, body_id: &str) -> Result<String, InvalidChunk> {
        check_chunk("motion-capture body", body_id)?;
        Ok(format!("{KEY_ROOT}/{}/mocap/{body_id}/pose", self.swarm))
    }

    /// `hcswarm/<swarm>/policy-server`: the policy servers' failover tokens live one chunk
    /// below it.
    pub fn policy_servers(&self) -> String {
        format!("{KEY_ROOT}/{}/policy-server", self.swarm)
    }

    /// `hcswarm/<swarm>/mocap/*/pose`: every tracked body's pose.
    pub fn all_mocap_poses(&self) -> String {
        format!("{KEY_ROOT}/{}/mocap/*/pose", self.swarm)
    }

    /// The robot id and topic of a concrete per-robot key of this swarm.
    pub fn parse_robot_key<'k>(&self, key: &'k str) -> Option<(&'k str, &'k str)> {
        let rest = key
            .strip_prefix(KEY_ROOT)?
            .strip_prefix('/')?
            .strip_prefix(self.swarm.as_str())?
            .strip_prefix("/robot/")?;
        let (id, topic) = rest.split_once('/')?;
        (!id.is_empty() && !topic.is_empty() && !topic.contains('/')).then_some((id, topic))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_and_parses_keys() {
        let keys = SwarmKeys::new("lab-1").unwrap();
        let k = keys.robot("epuck_07", RobotTopic::Obs).unwrap();
        assert_eq!(k, "hcswarm/lab-1/robot/epuck_07/obs");
        assert_eq!(keys.parse_robot_key(&k), Some(("epuck_07", "obs")));
        assert_eq!(
            keys.all_robots(RobotTopic::Action),
            "hcswarm/lab-1/robot/*/action"
        );
        assert_eq!(
            keys.mocap_pose("r2").unwrap(),
            "hcswarm/lab-1/mocap/r2/pose"
        );
        assert_eq!(keys.parse_robot_key("hcswarm/other/robot/a/obs"), None);
    }

    #[test]
    fn refuses_chunks_that_would_change_the_key() {
        assert!(SwarmKeys::new("").is_err());
        assert!(SwarmKeys::new("a/b").is_err());
        let keys = SwarmKeys::new("s").unwrap();
        for bad in ["*", "**", "a/b", "$x", "", "robot?"] {
            assert!(keys.robot(bad, RobotTopic::Obs).is_err(), "{bad}");
        }
    }
}
