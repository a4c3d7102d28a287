//! The virtual gripper and cutter.
//!
//! An action takes time, and it succeeds only if the tool centre point is really at a target: within
//! the crop's capture tolerance of a target's true centre. A grasped or cut target leaves the world (it
//! is no longer rendered), so what the controller believes is checked against what happened.

use crate::arm::VirtualArm;
use crate::world::World;
use drivers::arm::Arm;
use drivers::clock::Clock;
use drivers::crop::Crop;
use drivers::effector::{EndEffector, ToolAction, ToolError, ToolStatus};
use nalgebra::Point3;
use std::sync::{Arc, Mutex};

/// How close to a target's centre the tool must be for the action to take it, metres.
pub fn capture_tolerance(crop: Crop) -> f64 {
    match crop {
        // A soft-finger gripper closes around a 60-90 mm fruit.
        Crop::Tomato => 0.012,
        // A blade 20 mm wide across a 25-35 mm stalk.
        Crop::Sugarcane => 0.008,
        // A comb that strips the cluster.
        Crop::Goji => 0.010,
        Crop::Camellia => 0.010,
    }
}

/// Seconds each action takes.
fn duration(action: ToolAction) -> f64 {
    match action {
        ToolAction::Grasp => 0.6,
        ToolAction::Cut => 0.4,
        ToolAction::Release => 0.3,
    }
}

struct Pending {
    action: ToolAction,
    done_at: f64,
    result: Result<(), String>,
}

/// The tool on the virtual arm's flange.
pub struct VirtualTool {
    arm: VirtualArm,
    world: Arc<Mutex<World>>,
    clock: Arc<dyn Clock>,
    tolerance: f64,
    pending: Option<Pending>,
    /// Ids of the targets taken, in order.
    pub taken: Vec<usize>,
}

impl VirtualTool {
    pub fn new(
        arm: VirtualArm,
        world: Arc<Mutex<World>>,
        clock: Arc<dyn Clock>,
        tolerance: f64,
    ) -> Self {
        Self {
            arm,
            world,
            clock,
            tolerance,
            pending: None,
            taken: Vec::new(),
        }
    }

    /// Takes the nearest unpicked target if the TCP is within tolerance of its centre.
    fn take_target(&mut self) -> Result<(), String> {
        let mut arm = self.arm.clone();
        let tcp = arm
            .state()
            .map_err(|e| e.to_string())?
            .tcp
            .translation
            .vector;
        let tcp = Point3::from(tcp);
        let mut world = self.world.lock().unwrap_or_else(|p| p.into_inner());
        let nearest = world
            .targets()
            .iter()
            .filter(|t| !t.picked)
            .map(|t| (t.id, (t.centre - tcp).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match nearest {
            Some((id, d)) if d <= self.tolerance => {
                world.pick(id);
                self.taken.push(id);
                Ok(())
            }
            Some((_, d)) => Err(format!(
                "nothing within {:.1} mm: nearest target {:.1} mm away",
                self.tolerance * 1e3,
                d * 1e3
            )),
            None => Err("no target left".to_string()),
        }
    }
}

impl EndEffector for VirtualTool {
    fn command(&mut self, action: ToolAction) -> Result<(), ToolError> {
        let now = self.clock.now();
        if let Some(p) = &self.pending
            && now < p.done_at
        {
            return Err(ToolError::Busy(p.action));
        }
        let result = match action {
            ToolAction::Grasp | ToolAction::Cut => self.take_target(),
            ToolAction::Release => Ok(()),
        };
        self.pending = Some(Pending {
            action,
            done_at: now + duration(action),
            result,
        });
        Ok(())
    }

    fn status(&mut self) -> Result<ToolStatus, ToolError> {
        let now = self.clock.now();
        Ok(match &self.pending {
            None => ToolStatus::Idle,
            Some(p) if now < p.done_at => ToolStatus::Busy(p.action),
            Some(p) => match &p.result {
                Ok(()) => ToolStatus::Done(p.action),
                Err(why) => ToolStatus::Failed(p.action, why.clone()),
            },
        })
    }
}
