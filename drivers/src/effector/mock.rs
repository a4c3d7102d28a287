//! A tool for unit tests whose outcomes are scripted.

use super::{EndEffector, ToolAction, ToolError, ToolStatus};
use std::collections::VecDeque;

/// Completes each action at once; a queued failure reason makes the next action fail instead.
#[derive(Debug, Default)]
pub struct MockEffector {
    status: Option<ToolStatus>,
    failures: VecDeque<Option<String>>,
    /// Every action commanded, in order.
    pub actions: Vec<ToolAction>,
}

impl MockEffector {
    pub fn new() -> Self {
        Self::default()
    }

    /// The next action fails with `reason` (`None`: succeeds).
    pub fn script(&mut self, reason: Option<&str>) {
        self.failures.push_back(reason.map(str::to_string));
    }
}

impl EndEffector for MockEffector {
    fn command(&mut self, action: ToolAction) -> Result<(), ToolError> {
        self.actions.push(action);
        self.status = Some(match self.failures.pop_front().flatten() {
            Some(reason) => ToolStatus::Failed(action, reason),
            None => ToolStatus::Done(action),
        });
        Ok(())
    }

    fn status(&mut self) -> Result<ToolStatus, ToolError> {
        Ok(self.status.clone().unwrap_or(ToolStatus::Idle))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripted_failure_then_success() {
        let mut tool = MockEffector::new();
        tool.script(Some("empty jaws"));
        tool.command(ToolAction::Grasp).unwrap();
        assert_eq!(
            tool.status().unwrap(),
            ToolStatus::Failed(ToolAction::Grasp, "empty jaws".into())
        );
        tool.command(ToolAction::Grasp).unwrap();
        assert_eq!(tool.status().unwrap(), ToolStatus::Done(ToolAction::Grasp));
    }
}
