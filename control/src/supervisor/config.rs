//! `[safety]`: the supervisor's limits as people write them (millimetres, degrees, as the rest of the
//! configuration file), checked field by field with errors that name the file, the field and the value.
//!
//! The example for the 700 mm arm of `default.toml` is `example.toml` beside this file (a test parses
//! and validates it, so it cannot rot):
//!
//! ```toml
#![doc = include_str!("example.toml")]
//! ```

use crate::config::{ConfigError, PoseMmDeg};
use serde::Deserialize;

/// ISO 10218-1:2011, 5.6 (reduced speed control): in reduced speed the TCP shall not exceed
/// 250 mm/s. A configured reduced speed above it is refused, not capped, so that nobody believes the
/// arm runs at a reduced speed that the standard would not call one.
pub const ISO_REDUCED_TCP_SPEED_MM_S: f64 = 250.0;

/// The `[safety]` section.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// The box (base frame) every body sphere must stay inside, on every sample of every path.
    pub workspace: BoxMm,
    /// Boxes (base frame) no body sphere may touch.
    #[serde(default)]
    pub keep_out: Vec<KeepOutMm>,
    /// Bounds the gripper: centre in the TCP frame.
    pub tool_sphere: SphereMm,
    /// Bounds the camera on the flange (eye-in-hand): centre in the camera's optical frame, placed by
    /// the nominal bracket pose `hand_eye.nominal`. Not used for a camera fixed in the cell.
    pub camera_sphere: SphereMm,
    /// Cap of the TCP speed, linear moves and (through the path's speed bound) joint moves.
    pub max_tcp_speed_mm_s: f64,
    /// Cap of every joint's speed in joint moves.
    pub max_joint_speed_deg_s: f64,
    /// Reduced speed mode (ISO 10218-1, 5.6): every move's TCP speed capped at
    /// `reduced_tcp_speed_mm_s`, for work with people near the arm.
    #[serde(default)]
    pub reduced_speed: bool,
    #[serde(default = "iso_reduced_tcp_speed")]
    pub reduced_tcp_speed_mm_s: f64,
    /// Plausible target volume in the camera frame: depth (optical z) range...
    pub target_depth_mm: [f64; 2],
    /// ...and the largest angle between the optical axis and the ray to the target: a cone, because the
    /// stereo field of view and the depth error both grow with the angle off the axis.
    pub target_max_off_axis_deg: f64,
    /// How far a hand-eye calibration may be from the bracket as designed.
    pub hand_eye: HandEyeBoundsMm,
}

fn iso_reduced_tcp_speed() -> f64 {
    ISO_REDUCED_TCP_SPEED_MM_S
}

/// An axis-aligned box, millimetres.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxMm {
    pub min_mm: [f64; 3],
    pub max_mm: [f64; 3],
}

/// A named keep-out box, millimetres.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeepOutMm {
    pub name: String,
    pub min_mm: [f64; 3],
    pub max_mm: [f64; 3],
}

/// A sphere fixed to a body, millimetres in the body's frame.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereMm {
    pub centre_mm: [f64; 3],
    pub radius_mm: f64,
}

/// The hand-eye bounds: the nominal bracket pose (camera -> flange eye-in-hand, camera -> base
/// eye-to-hand, as `camera.true_mount`) and the largest translation and rotation away from it.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeBoundsMm {
    pub nominal: PoseMmDeg,
    pub max_offset_mm: f64,
    pub max_rotation_deg: f64,
}

impl SafetyConfig {
    /// Checks every field; `file` is where the section came from, for the error.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let invalid = |field: &str, value: &dyn std::fmt::Debug, why: &str| ConfigError::Invalid {
            file: file.to_string(),
            field: format!("safety.{field}"),
            value: format!("{value:?}"),
            why: why.to_string(),
        };
        check_box("workspace", &self.workspace.min_mm, &self.workspace.max_mm)
            .map_err(|(field, value, why)| invalid(&field, &value, why))?;
        for (i, k) in self.keep_out.iter().enumerate() {
            if k.name.trim().is_empty() {
                return Err(invalid(
                    &format!("keep_out[{i}].name"),
                    &k.name,
                    "must not be empty",
                ));
            }
            if self.keep_out[..i].iter().any(|o| o.name == k.name) {
                return Err(invalid(
                    &format!("keep_out[{i}].name"),
                    &k.name,
                    "names a keep-out box twice (a refusal names its box)",
                ));
            }
            check_box(&format!("keep_out[{i}]"), &k.min_mm, &k.max_mm)
                .map_err(|(field, value, why)| invalid(&field, &value, why))?;
        }
        for (name, s) in [
            ("tool_sphere", &self.tool_sphere),
            ("camera_sphere", &self.camera_sphere),
        ] {
            if !s.centre_mm.iter().all(|v| v.is_finite()) {
                return Err(invalid(
                    &format!("{name}.centre_mm"),
                    &s.centre_mm,
                    "must be finite",
                ));
            }
            if !(s.radius_mm.is_finite() && s.radius_mm > 0.0) {
                return Err(invalid(
                    &format!("{name}.radius_mm"),
                    &s.radius_mm,
                    "must be a positive number",
                ));
            }
            let w = &self.workspace;
            let smallest = (0..3)
                .map(|a| w.max_mm[a] - w.min_mm[a])
                .fold(f64::INFINITY, f64::min);
            if 2.0 * s.radius_mm >= smallest {
                return Err(invalid(
                    &format!("{name}.radius_mm"),
                    &s.radius_mm,
                    "the sphere does not fit in the workspace box",
                ));
            }
        }
        for (field, v) in [
            ("max_tcp_speed_mm_s", self.max_tcp_speed_mm_s),
            ("max_joint_speed_deg_s", self.max_joint_speed_deg_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(field, &v, "must be a positive number"));
            }
        }
        let r = self.reduced_tcp_speed_mm_s;
        if !(r.is_finite() && r > 0.0 && r <= ISO_REDUCED_TCP_SPEED_MM_S) {
            return Err(invalid(
                "reduced_tcp_speed_mm_s",
                &r,
                "must be positive and at most 250 (ISO 10218-1, 5.6: reduced speed is at most 250 mm/s)",
            ));
        }
        let [near, far] = self.target_depth_mm;
        if !(near.is_finite() && far.is_finite() && near > 0.0 && near < far) {
            return Err(invalid(
                "target_depth_mm",
                &self.target_depth_mm,
                "must be [near, far] with 0 < near < far",
            ));
        }
        let a = self.target_max_off_axis_deg;
        if !(a.is_finite() && a > 0.0 && a < 90.0) {
            return Err(invalid(
                "target_max_off_axis_deg",
                &a,
                "must be more than 0 and less than 90",
            ));
        }
        let h = &self.hand_eye;
        if !h
            .nominal
            .xyz_mm
            .iter()
            .chain(&h.nominal.rpy_deg)
            .all(|v| v.is_finite())
        {
            return Err(invalid("hand_eye.nominal", &h.nominal, "must be finite"));
        }
        if !(h.max_offset_mm.is_finite() && h.max_offset_mm > 0.0) {
            return Err(invalid(
                "hand_eye.max_offset_mm",
                &h.max_offset_mm,
                "must be a positive number",
            ));
        }
        if !(h.max_rotation_deg.is_finite()
            && h.max_rotation_deg > 0.0
            && h.max_rotation_deg <= 180.0)
        {
            return Err(invalid(
                "hand_eye.max_rotation_deg",
                &h.max_rotation_deg,
                "must be more than 0 and at most 180",
            ));
        }
        Ok(())
    }
}

/// A box's corners finite and `min < max` on every axis: the field, the value and why, if not.
fn check_box(
    field: &str,
    min: &[f64; 3],
    max: &[f64; 3],
) -> Result<(), (String, [[f64; 3]; 2], &'static str)> {
    if !min.iter().chain(max).all(|v| v.is_finite()) {
        return Err((field.to_string(), [*min, *max], "corners must be finite"));
    }
    if let Some(axis) = (0..3).find(|&a| min[a] >= max[a]) {
        return Err((
            format!("{field}.{}", ["x", "y", "z"][axis]),
            [*min, *max],
            "min_mm must be less than max_mm on every axis",
        ));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The example `[safety]` section for the 700 mm arm.
    pub(crate) const EXAMPLE_TOML: &str = include_str!("example.toml");

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        safety: SafetyConfig,
    }

    /// Parses a file holding a `[safety]` section and validates it.
    pub(crate) fn parse(text: &str, file: &str) -> Result<SafetyConfig, ConfigError> {
        let f: File = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.to_string(),
            message: e.message().to_string(),
        })?;
        f.safety.validate(file)?;
        Ok(f.safety)
    }

    pub(crate) fn example() -> SafetyConfig {
        parse(EXAMPLE_TOML, "example.toml").expect("the example is valid")
    }

    #[test]
    fn the_example_for_the_700mm_arm_is_valid() {
        let c = example();
        assert!(!c.reduced_speed);
        assert_eq!(c.reduced_tcp_speed_mm_s, 250.0);
        assert!(!c.keep_out.is_empty());
    }

    fn error_of(from: &str, to: &str) -> String {
        assert!(EXAMPLE_TOML.contains(from), "fixture lacks {from:?}");
        parse(&EXAMPLE_TOML.replace(from, to), "cell.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_reduced_speed_above_the_iso_limit_is_refused_naming_file_field_and_value() {
        let e = error_of(
            "reduced_tcp_speed_mm_s = 250.0",
            "reduced_tcp_speed_mm_s = 300.0",
        );
        assert!(
            e.starts_with("cell.toml:")
                && e.contains("safety.reduced_tcp_speed_mm_s")
                && e.contains("300"),
            "{e}"
        );
        // Left out, it is the standard's 250 mm/s.
        let c = parse(
            &EXAMPLE_TOML.replace("reduced_tcp_speed_mm_s = 250.0\n", ""),
            "cell.toml",
        )
        .unwrap();
        assert_eq!(c.reduced_tcp_speed_mm_s, ISO_REDUCED_TCP_SPEED_MM_S);
    }

    #[test]
    fn bad_boxes_spheres_and_bounds_are_refused_by_field() {
        let e = error_of("max_mm = [800.0, 650.0", "max_mm = [-400.0, 650.0");
        assert!(e.contains("safety.workspace.x"), "{e}");
        let e = error_of("radius_mm = 70.0", "radius_mm = -1.0");
        assert!(
            e.contains("safety.tool_sphere.radius_mm") && e.contains("-1"),
            "{e}"
        );
        let e = error_of(
            "target_depth_mm = [150.0, 900.0]",
            "target_depth_mm = [900.0, 150.0]",
        );
        assert!(e.contains("safety.target_depth_mm"), "{e}");
        let e = error_of("max_offset_mm = 10.0", "max_offset_mm = nan");
        assert!(
            e.contains("safety.hand_eye.max_offset_mm") && e.contains("NaN"),
            "{e}"
        );
        let e = error_of("name = \"post\"", "name = \"cabinet\"");
        assert!(
            e.contains("safety.keep_out[1].name") && e.contains("cabinet"),
            "{e}"
        );
        let e = error_of(
            "max_joint_speed_deg_s = 120.0",
            "max_joint_speed_deg_s = 0.0",
        );
        assert!(e.contains("safety.max_joint_speed_deg_s"), "{e}");
    }

    #[test]
    fn unknown_fields_are_refused() {
        let e = error_of("[safety]\n", "[safety]\nmax_speed = 3.0\n");
        assert!(e.contains("max_speed"), "{e}");
    }
}
