//! Frames and transforms, hand-eye calibration, and the conversion of camera measurements into the
//! arm's base frame.
//!
//! Calibration ([`calibrate`]): the seven closed-form methods OpenCV offers behind one [`Solver`] trait
//! ([`classic`]), the robust joint refinement `nls` ([`nls`]), a refusal of degenerate motion sets
//! ([`degeneracy`]), quality in task units ([`quality`]) and point-pair registration with its predicted
//! target registration error for probe-touch rigs ([`registration`]). A result is kept in the typed
//! transform file ([`transform_file`]).
//!
//! Points and transforms carry their frame in the type: a [`Point<Camera>`] cannot be passed where a
//! [`Point<Base>`] is expected, and a [`Transform<Camera, Flange>`] composes only with a transform that
//! starts at [`Flange`]. The only way from the camera frame to the base frame is through a transform
//! that says so, which is what [`eye_in_hand`] and [`eye_to_hand`] build. This is the homogeneous
//! conversion of the Camellia paper (004, Eq. 7), made impossible to apply the wrong way round.
//!
//! The same code with the frames right compiles (this example guards the two below against failing
//! for some other reason):
//!
//! ```
//! use handeye::{Base, Camera, Flange, Point, Transform};
//! fn wants_base(_: Point<Base>) {}
//! let p = Point::<Camera>::new(0.1, 0.0, 0.4);
//! let cam_to_flange = Transform::<Camera, Flange>::identity();
//! let flange_to_base = Transform::<Flange, Base>::identity();
//! wants_base((flange_to_base * cam_to_flange).apply(&p));
//! ```
//!
//! ```compile_fail
//! use handeye::{Base, Camera, Point};
//! fn wants_base(_: Point<Base>) {}
//! let p = Point::<Camera>::new(0.1, 0.0, 0.4);
//! wants_base(p); // a camera-frame point is not a base-frame point
//! ```
//!
//! ```compile_fail
//! use handeye::{Base, Camera, Flange, Transform};
//! let cam_to_flange = Transform::<Camera, Flange>::identity();
//! let cam_to_base = Transform::<Camera, Base>::identity();
//! let _ = cam_to_base * cam_to_flange; // Flange -> ? does not chain after Camera -> Base
//! ```

pub mod calibration;
pub mod classic;
pub mod degeneracy;
pub mod error;
pub mod frames;
pub mod nls;
pub mod quality;
pub mod registration;
pub mod reprojection;
pub mod rotation;
pub mod solver;
pub mod station;
pub mod transform_file;

pub use calibration::{Calibration, calibrate};
pub use error::{Degeneracy, Error};
pub use frames::{Base, Camera, Flange, Frame, Point, Tool, Transform};
pub use solver::{Estimate, Method, Solver};
pub use station::{Mode, Problem, Station};

/// How the camera is mounted, with the transform that places it: the controller's one model of the
/// mount (the hand-eye result it was given), from which every camera -> base conversion is made.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mount {
    /// On the flange: camera -> flange.
    EyeInHand(Transform<Camera, Flange>),
    /// Fixed in the cell: camera -> base.
    EyeToHand(Transform<Camera, Base>),
}

impl Mount {
    /// The calibration problem this mount poses.
    pub fn mode(&self) -> Mode {
        match self {
            Mount::EyeInHand(_) => Mode::EyeInHand,
            Mount::EyeToHand(_) => Mode::EyeToHand,
        }
    }

    /// Camera -> base with the flange at `flange` (which a fixed camera ignores).
    pub fn camera_to_base(&self, flange: &Transform<Flange, Base>) -> Transform<Camera, Base> {
        match self {
            Mount::EyeInHand(x) => eye_in_hand(flange, x),
            Mount::EyeToHand(t) => eye_to_hand(t),
        }
    }
}

/// Camera -> base for a camera on the flange: the flange pose at capture time composed with the hand-eye
/// transform (camera -> flange).
pub fn eye_in_hand(
    flange_in_base: &Transform<Flange, Base>,
    camera_in_flange: &Transform<Camera, Flange>,
) -> Transform<Camera, Base> {
    *flange_in_base * *camera_in_flange
}

/// Camera -> base for a camera fixed in the cell: the hand-eye result itself.
pub fn eye_to_hand(camera_in_base: &Transform<Camera, Base>) -> Transform<Camera, Base> {
    *camera_in_base
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Vector3};

    #[test]
    fn a_mount_converts_through_the_flange_only_when_the_camera_is_on_it() {
        let x = Transform::<Camera, Flange>::from_isometry(Isometry3::translation(0.0, 0.1, -0.1));
        let fixed = Transform::<Camera, Base>::from_isometry(Isometry3::translation(1.0, 0.0, 0.5));
        let flange = Transform::<Flange, Base>::from_isometry(Isometry3::new(
            Vector3::new(0.4, 0.0, 0.6),
            Vector3::new(0.0, 0.5, 0.0),
        ));
        let p = Point::<Camera>::new(0.0, 0.0, 0.3);
        let on = Mount::EyeInHand(x);
        assert_eq!(on.mode(), Mode::EyeInHand);
        let want = (flange * x).apply(&p);
        assert!(on.camera_to_base(&flange).apply(&p).distance(&want) < 1e-15);
        let off = Mount::EyeToHand(fixed);
        assert_eq!(off.mode(), Mode::EyeToHand);
        assert_eq!(off.camera_to_base(&flange).apply(&p), fixed.apply(&p));
        assert_eq!(
            Mode::EyeToHand.to_string().parse::<Mode>(),
            Ok(Mode::EyeToHand)
        );
    }

    #[test]
    fn eye_in_hand_conversion_matches_the_matrix_product() {
        let flange = Isometry3::new(Vector3::new(0.3, -0.1, 0.5), Vector3::new(0.1, 0.2, -0.3));
        let hand_eye = Isometry3::new(Vector3::new(0.0, -0.07, 0.03), Vector3::new(0.0, 0.02, 0.0));
        let t = eye_in_hand(
            &Transform::<Flange, Base>::from_isometry(flange),
            &Transform::<Camera, Flange>::from_isometry(hand_eye),
        );
        let p = Point::<Camera>::new(0.02, -0.01, 0.45);
        let expected = flange * hand_eye * nalgebra::Point3::new(0.02, -0.01, 0.45);
        assert!((t.apply(&p).coords() - expected.coords).norm() < 1e-12);
    }

    #[test]
    fn eye_to_hand_is_the_fixed_transform() {
        let mount = Isometry3::new(Vector3::new(-0.2, 0.0, 1.0), Vector3::new(0.0, 1.2, 0.0));
        let t = eye_to_hand(&Transform::from_isometry(mount));
        let p = Point::<Camera>::new(0.0, 0.0, 0.5);
        assert!(
            (t.apply(&p).coords() - (mount * nalgebra::Point3::new(0.0, 0.0, 0.5)).coords).norm()
                < 1e-12
        );
    }
}
