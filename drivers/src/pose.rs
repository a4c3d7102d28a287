//! A rigid transform as people write it in a file: millimetres and roll-pitch-yaw degrees.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Millimetres and roll-pitch-yaw degrees, R = Rz(yaw) Ry(pitch) Rx(roll): the fixed-axis x-y-z
/// convention of ROS's URDF `rpy` (REP 103) and of nalgebra's `from_euler_angles`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseMmDeg {
    pub xyz_mm: [f64; 3],
    pub rpy_deg: [f64; 3],
}

impl PoseMmDeg {
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz_mm.map(mm_to_m);
        let [r, p, w] = self.rpy_deg.map(f64::to_radians);
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, w),
        )
    }

    /// The pose of `iso`, each number the shortest decimal that reads back as the same metres or
    /// radians ([`shortest_decimal`]), so that a written file shows `120.0`, not `119.99999999999999`.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        let (r, p, w) = iso.rotation.euler_angles();
        let t = iso.translation.vector;
        Self {
            xyz_mm: [t.x, t.y, t.z].map(|m| shortest_decimal(m, 1e3, mm_to_m)),
            rpy_deg: [r, p, w].map(|a| shortest_decimal(a, RAD_TO_DEG, f64::to_radians)),
        }
    }
}

/// Degrees in a radian, as `f64::to_degrees` multiplies.
pub const RAD_TO_DEG: f64 = 180.0 / std::f64::consts::PI;

/// Millimetres to metres, the one conversion every reader of millimetres uses (a writer's
/// [`shortest_decimal`] inverts exactly this). A division, which IEEE 754 rounds correctly: 350 mm
/// is the double nearest 0.35 m, as the literal `0.35` is, where `350.0 * 1e-3` is one ulp above.
pub fn mm_to_m(mm: f64) -> f64 {
    mm / 1000.0
}

/// `si` in a unit of `per_si` units to one SI unit, written with the fewest decimals for which `back`
/// gives `si` again exactly. Where no decimal does (a rounded product can step over a double), the
/// plain product, which reads back within an ulp or two.
pub fn shortest_decimal(si: f64, per_si: f64, back: fn(f64) -> f64) -> f64 {
    let value = si * per_si;
    (0..=17)
        .filter_map(|decimals| format!("{value:.decimals$}").parse::<f64>().ok())
        .find(|d| back(*d) == si)
        .unwrap_or(value)
        // -0.0 would be written "-0.0".
        + 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_reads_back_from_its_isometry() {
        let pose = PoseMmDeg {
            xyz_mm: [12.5, -70.0, 1100.0],
            rpy_deg: [10.0, -35.0, 170.0],
        };
        let iso = pose.isometry();
        // R = Rz(yaw) Ry(pitch) Rx(roll), applied to the x axis: yaw and pitch only.
        let (p, w) = (-35f64.to_radians(), 170f64.to_radians());
        let x = iso.rotation * nalgebra::Vector3::x();
        assert!(
            (x - nalgebra::Vector3::new(p.cos() * w.cos(), p.cos() * w.sin(), -p.sin())).norm()
                < 1e-12
        );
        let back = PoseMmDeg::from_isometry(&iso);
        assert_eq!(back.xyz_mm, pose.xyz_mm, "shortest decimals");
        for k in 0..3 {
            assert!(
                (back.rpy_deg[k] - pose.rpy_deg[k]).abs() < 1e-10,
                "{back:?}"
            );
        }
    }

    #[test]
    fn shortest_decimal_is_exact_and_short() {
        assert_eq!(mm_to_m(350.0), 0.35, "correctly rounded");
        for mm in [0.0, 120.0, 399.1, -42.0, 0.05, 1234.5678] {
            let m = mm_to_m(mm);
            let d = shortest_decimal(m, 1e3, mm_to_m);
            assert_eq!(mm_to_m(d), m);
            assert_eq!(d, mm, "{mm} written as {d}");
        }
        let deg = 170f64;
        assert_eq!(
            shortest_decimal(deg.to_radians(), RAD_TO_DEG, f64::to_radians),
            170.0
        );
    }
}
