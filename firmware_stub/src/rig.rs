//! The virtual harvester: world, arm, tool and stereo camera over one simulated clock. The tool is
//! the effect the arm controller's firmware applies to the world (it is driven over the arm's link).
//!
//! The camera renders from where it really is: on the flange at the arm's current pose (eye-in-hand)
//! or fixed in the cell (eye-to-hand). Capture stamps come from the simulated clock.
//!
//! Where it really is is a [`Mount`], the one model of the camera mount (`handeye::Mount`): here the
//! ground truth the renderer draws from, in the controller the calibrated belief. The emulator
//! converts camera -> base only through it, as the controller does.

use crate::arm::VirtualArm;
use crate::effector::WorldTool;
use crate::render::{RenderOptions, StereoRenderer};
use crate::world::World;
use drivers::arm::{Arm, ArmModel};
use drivers::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
use drivers::clock::{Clock, SimClock};
pub use handeye::Mount;
use handeye::Transform;
use nalgebra::Isometry3;
use std::sync::{Arc, Mutex};

/// The left camera's pose in the base frame with the flange at `flange` (base frame).
pub fn camera_in_base(mount: &Mount, flange: &Isometry3<f64>) -> Isometry3<f64> {
    *mount
        .camera_to_base(&Transform::from_isometry(*flange))
        .isometry()
}

/// The emulated stereo camera.
pub struct SimStereoCamera {
    renderer: StereoRenderer,
    world: Arc<Mutex<World>>,
    arm: VirtualArm,
    mount: Mount,
    clock: Arc<dyn Clock>,
    frames: u64,
}

impl SimStereoCamera {
    /// The left camera's pose in the base frame right now.
    pub fn camera_in_base(&self) -> Result<Isometry3<f64>, CameraError> {
        let mut arm = self.arm.clone();
        let s = arm
            .state()
            .map_err(|e| CameraError::Other(format!("arm state: {e}")))?;
        Ok(camera_in_base(&self.mount, &s.flange))
    }
}

impl StereoCamera for SimStereoCamera {
    fn calibration(&self) -> &StereoCalibration {
        self.renderer.rig()
    }

    fn next_pair(&mut self) -> Result<StereoFrame, CameraError> {
        let pose = self.camera_in_base()?;
        let world = self.world.lock().unwrap_or_else(|p| p.into_inner()).clone();
        self.frames += 1;
        let r = self.renderer.render(&world, &pose, self.frames);
        let stamp = self.clock.now();
        Ok(StereoFrame {
            left: r.left,
            right: r.right,
            left_stamp_s: stamp,
            right_stamp_s: stamp,
            calibration_id: self.renderer.rig().id.clone(),
        })
    }
}

/// Everything a simulated harvest drives.
pub struct SimRig {
    pub clock: SimClock,
    pub world: Arc<Mutex<World>>,
    pub arm: VirtualArm,
    pub tool: WorldTool,
    pub camera: SimStereoCamera,
}

impl SimRig {
    pub fn new(
        world: World,
        model: ArmModel,
        rig: StereoCalibration,
        mount: Mount,
        render: RenderOptions,
        capture_tolerance: f64,
    ) -> Self {
        let clock = SimClock::new();
        let shared: Arc<dyn Clock> = Arc::new(clock.clone());
        let world = Arc::new(Mutex::new(world));
        let arm = VirtualArm::new(model, shared.clone());
        let tool = WorldTool::new(world.clone(), capture_tolerance);
        let camera = SimStereoCamera {
            renderer: StereoRenderer::new(rig, render),
            world: world.clone(),
            arm: arm.clone(),
            mount,
            clock: shared,
            frames: 0,
        };
        Self {
            clock,
            world,
            arm,
            tool,
            camera,
        }
    }
}
