//! A camera whose view changes: each frame is exposed at its trigger (or its free-running frame
//! tick) and developed later, so that the image is what the camera saw when the frame was stamped.
//!
//! The robot cell's cameras ride on the arm (`crate::cell`): the exposure samples the arm's pose
//! and the world at the trigger, under the camera's lock, which must therefore be quick; the render
//! from that pose takes hundreds of milliseconds and happens in the stream thread, outside the
//! lock, so that GVCP (heartbeats, register reads, the other camera's triggers) is answered
//! meanwhile.

use super::scene::Scene;

/// What a live camera sees.
pub trait LiveView: Send + Sync {
    /// Opens the shutter now: samples what the camera sees at this instant. Called with the
    /// camera's state locked: it must not block for long.
    fn expose(&self) -> Exposure;
}

/// One exposure, not yet developed.
pub struct Exposure(Box<dyn FnOnce() -> Scene + Send>);

impl Exposure {
    /// An exposure developed by `develop`, which may take long.
    pub fn new(develop: impl FnOnce() -> Scene + Send + 'static) -> Self {
        Self(Box::new(develop))
    }

    /// The sensor image of this exposure.
    pub fn develop(self) -> Scene {
        (self.0)()
    }
}
