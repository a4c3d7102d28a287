//! The virtual gripper and cutter: what a tool action does to the virtual row.
//!
//! An action succeeds only if the tool centre point is really at a target: within the crop's capture
//! tolerance of a target's true centre. A grasped or cut target leaves the world (it is no longer
//! rendered), so what the controller believes is checked against what happened. The tool is driven
//! over the arm's link, as on a real cell: the controller firmware owns its timing and interlocks and
//! asks this [`ToolEffect`] only whether the action took anything.

use crate::arm::VirtualArm;
use crate::controller::firmware::{ToolEffect, tool_duration};
use crate::world::World;
use drivers::arm::Arm;
use drivers::clock::Clock;
use drivers::crop::Crop;
use drivers::effector::{EndEffector, ToolAction, ToolError, ToolStatus};
use nalgebra::{Isometry3, Point3};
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

/// The tool on the virtual arm's flange, acting on the shared world. Clones share the world and the
/// record of what was taken.
#[derive(Clone)]
pub struct WorldTool {
    world: Arc<Mutex<World>>,
    tolerance: f64,
    taken: Arc<Mutex<Vec<usize>>>,
}

impl WorldTool {
    pub fn new(world: Arc<Mutex<World>>, tolerance: f64) -> Self {
        Self {
            world,
            tolerance,
            taken: Arc::default(),
        }
    }

    /// Ids of the targets taken so far, in order.
    pub fn taken(&self) -> Vec<usize> {
        self.taken.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Takes the nearest unpicked target if the TCP is within tolerance of its centre.
    fn take_target(&mut self, tcp: Point3<f64>) -> Result<(), String> {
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
                self.taken
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push(id);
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

impl ToolEffect for WorldTool {
    fn act(&mut self, action: ToolAction, tcp: &Isometry3<f64>) -> Result<(), String> {
        match action {
            ToolAction::Grasp | ToolAction::Cut => {
                self.take_target(Point3::from(tcp.translation.vector))
            }
            ToolAction::Release => Ok(()),
        }
    }
}

/// The tool as a device of its own, for an arm whose link does not carry tool messages (the
/// simulator's CAN drives): each action takes the controller firmware's time on the simulated
/// clock, acts on the world at the virtual arm's TCP as it ends, and is cut short by a stop of the
/// arm while it runs, as the firmware's tool is.
pub struct ClockedTool {
    effect: WorldTool,
    arm: VirtualArm,
    clock: Arc<dyn Clock>,
    /// The action in progress or last ended.
    last: Option<Action>,
}

/// A tool action: when it ends, and once it has, what it did.
struct Action {
    action: ToolAction,
    until: f64,
    ended: Option<Result<(), String>>,
}

impl ClockedTool {
    pub fn new(effect: WorldTool, arm: VirtualArm, clock: Arc<dyn Clock>) -> Self {
        Self {
            effect,
            arm,
            clock,
            last: None,
        }
    }
}

impl EndEffector for ClockedTool {
    fn command(&mut self, action: ToolAction) -> Result<(), ToolError> {
        if let Ok(ToolStatus::Busy(busy)) = self.status() {
            return Err(ToolError::Busy(busy));
        }
        self.last = Some(Action {
            action,
            until: self.clock.now() + tool_duration(action),
            ended: None,
        });
        Ok(())
    }

    fn status(&mut self) -> Result<ToolStatus, ToolError> {
        let Some(Action {
            action,
            until,
            ended,
        }) = &mut self.last
        else {
            return Ok(ToolStatus::Idle);
        };
        if ended.is_none() {
            let s = self
                .arm
                .state()
                .map_err(|e| ToolError::Disconnected(e.to_string()))?;
            if s.estop || s.protective_stop || s.fault.is_some() {
                *ended = Some(Err("cut short by a stop of the arm".into()));
            } else if self.clock.now() >= *until {
                *ended = Some(self.effect.act(*action, &s.tcp));
            }
        }
        Ok(match ended {
            None => ToolStatus::Busy(*action),
            Some(Ok(())) => ToolStatus::Done(*action),
            Some(Err(why)) => ToolStatus::Failed(*action, why.clone()),
        })
    }
}
