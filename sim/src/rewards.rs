//! Reward terms, shared by the whole team each control step (docs/tasks.md).
//! Kept stable: bundled models were trained on them.

/// Every control step costs this much, so faster completion earns more.
pub const STEP_COST: f32 = 0.01;
/// Penalty for each pair of robots in contact during a control step.
pub const ROBOT_COLLISION: f32 = 0.1;
/// Penalty for each robot touching a static obstacle during a control step.
pub const OBSTACLE_COLLISION: f32 = 0.05;
/// Weight of the potential `Phi = -PROGRESS * D / A` of the progress term.
pub const PROGRESS: f32 = 5.0;
/// Bonus on completing the task.
pub const COMPLETION: f32 = 5.0;
