//! The three cooperative tasks, named once for every crate.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A cooperative task of the bundled simulator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Predators catch one prey that flees along a random trajectory.
    PredatorPrey,
    /// The team gathers from random starts.
    Rendezvous,
    /// The team passes two obstacles to reach a target region.
    Navigation,
}

impl Task {
    /// Every task, in a fixed order.
    pub const ALL: [Task; 3] = [Task::PredatorPrey, Task::Rendezvous, Task::Navigation];

    /// The kebab-case name used on the command line, in manifests and on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Task::PredatorPrey => "predator-prey",
            Task::Rendezvous => "rendezvous",
            Task::Navigation => "navigation",
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A task name that is not one of [`Task::ALL`].
#[derive(Debug, thiserror::Error)]
#[error("unknown task {0:?}: expected one of predator-prey, rendezvous, navigation")]
pub struct UnknownTask(pub String);

impl FromStr for Task {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| UnknownTask(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for t in Task::ALL {
            assert_eq!(t.name().parse::<Task>().unwrap(), t);
        }
        let err = "prey".parse::<Task>().unwrap_err().to_string();
        assert!(err.contains("unknown task \"prey\""), "{err}");
    }
}
