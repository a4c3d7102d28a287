//! The cell's tool: the world's own rule ([`WorldTool`]: an action takes a target only when the TCP
//! is within the crop's capture tolerance of its true centre, and a taken target leaves the world),
//! handed to the firmware as its tool effect, with each grasp and cut told to the referee: the
//! target it took and how far the TCP was from that target's true centre, or why it took nothing.

use super::referee::Referee;
use crate::controller::firmware::ToolEffect;
use crate::effector::WorldTool;
use crate::world::World;
use drivers::effector::ToolAction;
use nalgebra::{Isometry3, Point3};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// The world's tool, refereed.
pub struct RefereedTool {
    tool: WorldTool,
    world: Arc<Mutex<World>>,
    referee: Arc<Mutex<Referee>>,
    start: Instant,
}

impl RefereedTool {
    /// `tool` acting on `world`, reported to `referee` with times since `start`.
    pub fn new(
        tool: WorldTool,
        world: Arc<Mutex<World>>,
        referee: Arc<Mutex<Referee>>,
        start: Instant,
    ) -> Self {
        Self {
            tool,
            world,
            referee,
            start,
        }
    }
}

impl ToolEffect for RefereedTool {
    fn act(&mut self, action: ToolAction, tcp: &Isometry3<f64>) -> Result<(), String> {
        let before = self.tool.taken().len();
        let result = self.tool.act(action, tcp);
        let taken = self.tool.taken().get(before).copied();
        let outcome = match (taken, &result) {
            (Some(id), _) => {
                let world = self.world.lock().unwrap_or_else(|p| p.into_inner());
                let centre = world
                    .targets()
                    .iter()
                    .find(|t| t.id == id)
                    .map(|t| t.centre);
                centre.map(|c| Ok((id, (c - Point3::from(tcp.translation.vector)).norm())))
            }
            (None, Err(why)) => Some(Err(why.clone())),
            // A release, or an action that took nothing and says it is fine: no pick.
            (None, Ok(())) => None,
        };
        if let Some(outcome) = outcome {
            let t_s = self.start.elapsed().as_secs_f64();
            self.referee
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .tool_action(t_s, action, outcome);
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::referee::Camera;
    use drivers::arm::ArmModel;

    #[test]
    fn a_grasp_at_a_target_takes_it_and_reports_its_error_and_a_miss_reports_why() {
        let centre = Point3::new(0.5, 0.0, 0.4);
        let world = Arc::new(Mutex::new(World::single_sphere(centre, 0.04)));
        let referee = Arc::new(Mutex::new(Referee::new(
            ArmModel::default_700mm(),
            None,
            Camera::Fixed,
        )));
        let mut tool = RefereedTool::new(
            WorldTool::new(Arc::clone(&world), 0.012),
            Arc::clone(&world),
            Arc::clone(&referee),
            Instant::now(),
        );
        let off = |dx: f64| Isometry3::translation(centre.x + dx, centre.y, centre.z);
        assert!(
            tool.act(ToolAction::Grasp, &off(0.020)).is_err(),
            "20 mm off"
        );
        assert!(tool.act(ToolAction::Grasp, &off(0.005)).is_ok());
        assert!(tool.act(ToolAction::Release, &off(0.005)).is_ok());
        assert!(
            world.lock().unwrap().targets()[0].picked,
            "taken from the world"
        );
        assert!(
            tool.act(ToolAction::Cut, &off(0.0)).is_err(),
            "nothing left"
        );
        let v = referee.lock().unwrap().verdict();
        assert_eq!(v.picks.succeeded.len(), 1);
        assert_eq!(v.picks.succeeded[0].target, Some(0));
        assert!((v.picks.succeeded[0].error_mm.unwrap() - 5.0).abs() < 1e-9);
        assert_eq!(v.picks.failed.len(), 2);
        assert!(
            v.picks.failed[0]
                .why
                .as_deref()
                .unwrap()
                .contains("20.0 mm")
        );
    }
}
