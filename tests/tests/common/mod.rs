//! Shared set-up: the scan view of the default eye-in-hand rig.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

/// The left camera looking along base +x, upright (camera x = base -y, camera y = base -z), at `x, y, z`.
pub fn camera_looking_forward(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}
