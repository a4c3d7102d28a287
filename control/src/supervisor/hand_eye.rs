//! Hand-eye plausibility: a calibration that puts the camera far from where its bracket holds it is a
//! failed calibration (a swapped station, a wrong pattern size, a degenerate motion set), and every
//! target converted through it would be wrong by as much. It is refused before any target is
//! planned, naming the file it came from, the offset and the bound.

use handeye::Mount;
use nalgebra::Isometry3;

/// The nominal bracket pose and how far a calibration may be from it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEyeBounds {
    /// Camera -> flange (eye-in-hand) or camera -> base (eye-to-hand), as designed.
    pub nominal: Isometry3<f64>,
    /// Metres.
    pub max_offset: f64,
    /// Radians.
    pub max_rotation: f64,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HandEyeError {
    #[error("{file}: the hand-eye transform is not finite")]
    NotFinite { file: String },
    #[error(
        "{file}: the hand-eye translation is {offset_mm:.1} mm from the nominal bracket pose, more than \
         the {bound_mm:.1} mm bound (safety.hand_eye.max_offset_mm)"
    )]
    Offset {
        file: String,
        offset_mm: f64,
        bound_mm: f64,
    },
    #[error(
        "{file}: the hand-eye rotation is {angle_deg:.2} deg from the nominal bracket pose, more than \
         the {bound_deg:.2} deg bound (safety.hand_eye.max_rotation_deg)"
    )]
    Rotation {
        file: String,
        angle_deg: f64,
        bound_deg: f64,
    },
}

impl HandEyeBounds {
    /// Checks `hand_eye`, read from `file`, against the bounds.
    pub fn check(&self, hand_eye: &Mount, file: &str) -> Result<(), HandEyeError> {
        let iso = match hand_eye {
            Mount::EyeInHand(t) => *t.isometry(),
            Mount::EyeToHand(t) => *t.isometry(),
        };
        let q = iso.rotation.quaternion();
        if !(iso.translation.vector.iter().all(|v| v.is_finite())
            && q.coords.iter().all(|v| v.is_finite()))
        {
            return Err(HandEyeError::NotFinite {
                file: file.to_string(),
            });
        }
        let offset = (iso.translation.vector - self.nominal.translation.vector).norm();
        if offset > self.max_offset {
            return Err(HandEyeError::Offset {
                file: file.to_string(),
                offset_mm: offset * 1e3,
                bound_mm: self.max_offset * 1e3,
            });
        }
        let angle = iso.rotation.angle_to(&self.nominal.rotation);
        if angle > self.max_rotation {
            return Err(HandEyeError::Rotation {
                file: file.to_string(),
                angle_deg: angle.to_degrees(),
                bound_deg: self.max_rotation.to_degrees(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::supervisor::testing::{example, supervisor};
    use handeye::Mode;
    use handeye::Transform;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    /// The example's nominal bracket pose moved by `offset_mm` and turned by `turn_deg` about x.
    fn calibrated(offset_mm: Vector3<f64>, turn_deg: f64) -> Mount {
        let nominal = example().hand_eye.nominal.isometry();
        let moved = Translation3::from(offset_mm * 1e-3)
            * nominal
            * UnitQuaternion::from_euler_angles(turn_deg.to_radians(), 0.0, 0.0);
        Mount::EyeInHand(Transform::from_isometry(moved))
    }

    #[test]
    fn a_calibration_20_mm_off_the_bracket_is_refused_with_a_10_mm_bound_and_2_mm_off_accepted() {
        let sup = supervisor(&example(), Mode::EyeInHand);
        let e = sup
            .check_hand_eye(
                &calibrated(Vector3::new(12.0, -16.0, 0.0), 0.0),
                "cal/handeye.toml",
            )
            .unwrap_err();
        assert!(
            matches!(e, HandEyeError::Offset { offset_mm, bound_mm, .. }
                if (offset_mm - 20.0).abs() < 1e-9 && bound_mm == 10.0),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(
            text.starts_with("cal/handeye.toml:")
                && text.contains("20.0 mm")
                && text.contains("10.0 mm"),
            "{text}"
        );
        assert_eq!(
            sup.check_hand_eye(
                &calibrated(Vector3::new(0.0, 2.0, 0.0), 1.0),
                "cal/handeye.toml"
            ),
            Ok(())
        );
    }

    #[test]
    fn a_calibration_turned_beyond_the_bound_or_not_finite_is_refused() {
        let sup = supervisor(&example(), Mode::EyeInHand);
        let e = sup
            .check_hand_eye(&calibrated(Vector3::zeros(), 5.0), "he.json")
            .unwrap_err();
        assert!(
            matches!(e, HandEyeError::Rotation { angle_deg, .. } if (angle_deg - 5.0).abs() < 1e-6),
            "{e:?}"
        );
        assert!(
            e.to_string().contains("5.00 deg") && e.to_string().contains("3.00 deg"),
            "{e}"
        );
        let e = sup
            .check_hand_eye(
                &calibrated(Vector3::new(f64::NAN, 0.0, 0.0), 0.0),
                "he.json",
            )
            .unwrap_err();
        assert_eq!(
            e,
            HandEyeError::NotFinite {
                file: "he.json".into()
            }
        );
    }
}
