//! End effectors: grippers for fruit, cutters for stalks, the probe for accuracy tests.

pub mod mock;

use serde::Serialize;
use std::fmt;

/// What the tool is told to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ToolAction {
    Grasp,
    Release,
    Cut,
}

impl fmt::Display for ToolAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ToolAction::Grasp => "grasp",
            ToolAction::Release => "release",
            ToolAction::Cut => "cut",
        })
    }
}

/// The tool's progress on its last command.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub enum ToolStatus {
    Idle,
    Busy(ToolAction),
    Done(ToolAction),
    /// The action ended without success (nothing in the jaws, blade jammed, ...).
    Failed(ToolAction, String),
}

#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error("tool busy with {0}")]
    Busy(ToolAction),
    /// The controller refused the command (an interlock: drives disabled, halted, e-stop).
    #[error("tool command refused: {0}")]
    Refused(String),
    #[error("tool disconnected: {0}")]
    Disconnected(String),
}

/// A gripper or cutter on the flange.
pub trait EndEffector {
    /// Starts an action; completion is read from [`EndEffector::status`].
    fn command(&mut self, action: ToolAction) -> Result<(), ToolError>;
    fn status(&mut self) -> Result<ToolStatus, ToolError>;
}
