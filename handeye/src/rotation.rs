//! Rotation helpers the solvers share: quaternions in `[w, x, y, z]` order with their left and right
//! product matrices, a logarithm that stays accurate near 0 and pi, and the nearest rotation to a
//! matrix (the orthogonal Procrustes projection, Horn 1988).

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3, Vector4};

/// The unit quaternion of `r` as `[w, x, y, z]` with `w >= 0` (the hemisphere every solver starts from).
pub fn quat_wxyz(r: &Matrix3<f64>) -> Vector4<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let v = Vector4::new(q.w, q.i, q.j, q.k);
    if v[0] < 0.0 { -v } else { v }
}

/// The rotation matrix of a (not necessarily normalised) quaternion `[w, x, y, z]`.
pub fn quat_to_matrix(q: &Vector4<f64>) -> Matrix3<f64> {
    let q = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
    UnitQuaternion::from_quaternion(q)
        .to_rotation_matrix()
        .into_inner()
}

/// `L(q)` with `L(q) p = q * p`.
pub fn left_product(q: &Vector4<f64>) -> Matrix4<f64> {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    Matrix4::new(w, -x, -y, -z, x, w, -z, y, y, z, w, -x, z, -y, x, w)
}

/// `R(q)` with `R(q) p = p * q`.
pub fn right_product(q: &Vector4<f64>) -> Matrix4<f64> {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    Matrix4::new(w, -x, -y, -z, x, w, z, -y, y, -z, w, x, z, y, -x, w)
}

/// Quaternion product `a * b`, both `[w, x, y, z]`.
pub fn quat_mul(a: &Vector4<f64>, b: &Vector4<f64>) -> Vector4<f64> {
    left_product(a) * b
}

/// The rotation vector (axis times angle) of a quaternion `[w, x, y, z]`: `2 atan2(|v|, w)` keeps full
/// precision at tiny angles, where `acos(w)` loses half the digits, and a negative `w` (a quaternion
/// whose sign was aligned with its partner) gives an angle just past pi on the same axis.
pub fn quat_log(q: &Vector4<f64>) -> Vector3<f64> {
    let v = Vector3::new(q[1], q[2], q[3]);
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    v * (2.0 * s.atan2(q[0]) / s)
}

/// The rotation vector of a rotation matrix, angle in `[0, pi]`.
pub fn log(r: &Matrix3<f64>) -> Vector3<f64> {
    quat_log(&quat_wxyz(r))
}

/// The rotation of a rotation vector.
pub fn exp(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*w).into_inner()
}

/// The rotation nearest to `m` in the Frobenius norm (SVD, with the sign fixed so `det = +1`).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * vt
}

/// The skew-symmetric matrix `[v]x` with `[v]x w = v x w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_match_nalgebra() {
        let a = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 1.1));
        let b = UnitQuaternion::from_scaled_axis(Vector3::new(-0.7, 0.4, 0.2));
        let wxyz = |q: &UnitQuaternion<f64>| Vector4::new(q.w, q.i, q.j, q.k);
        let ab = wxyz(&(a * b));
        assert!((left_product(&wxyz(&a)) * wxyz(&b) - ab).norm() < 1e-15);
        assert!((right_product(&wxyz(&b)) * wxyz(&a) - ab).norm() < 1e-15);
    }

    #[test]
    fn log_is_accurate_at_tiny_and_half_turn_angles() {
        for w in [
            Vector3::new(1e-9, -2e-9, 3e-10),
            Vector3::new(0.0, 0.0, std::f64::consts::PI - 1e-9),
            Vector3::new(0.5, 0.3, -0.2),
        ] {
            let back = log(&exp(&w));
            assert!(
                (back - w).norm() < 1e-12 * w.norm().max(1.0),
                "{w} -> {back}"
            );
        }
    }

    #[test]
    fn nearest_rotation_of_a_scaled_rotation_is_the_rotation() {
        let r = exp(&Vector3::new(0.2, 1.0, -0.4));
        assert!((nearest_rotation(&(r * 3.0)) - r).norm() < 1e-12);
        assert!((nearest_rotation(&(-r)).determinant() - 1.0).abs() < 1e-12);
    }
}
