//! Plain-array 3-vector arithmetic for the inner loops (ray casting, texture, shading).
//!
//! The workspace's test builds compile this crate at opt-level 1, where nalgebra's generic
//! operators are not inlined and cost some twenty times more than the arithmetic itself. These
//! helpers are forced inline, and read nalgebra values through their public storage, so the hot
//! paths run nearly as fast in test builds as in release while the API stays nalgebra.

use nalgebra::{Matrix3, Point3, Vector3};

pub(crate) type V3 = [f64; 3];

#[inline(always)]
pub(crate) fn v3(v: &Vector3<f64>) -> V3 {
    v.data.0[0]
}

#[inline(always)]
pub(crate) fn p3(p: &Point3<f64>) -> V3 {
    p.coords.data.0[0]
}

#[inline(always)]
pub(crate) fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline(always)]
pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline(always)]
pub(crate) fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// `a + b * s`.
#[inline(always)]
pub(crate) fn axpy(a: V3, b: V3, s: f64) -> V3 {
    [a[0] + b[0] * s, a[1] + b[1] * s, a[2] + b[2] * s]
}

#[inline(always)]
pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
pub(crate) fn norm2(a: V3) -> f64 {
    dot(a, a)
}

#[inline(always)]
pub(crate) fn normalize(a: V3) -> V3 {
    scale(a, 1.0 / norm2(a).sqrt())
}

/// `m * a` (nalgebra stores matrices column by column).
#[inline(always)]
pub(crate) fn mat_mul(m: &Matrix3<f64>, a: V3) -> V3 {
    let c = &m.data.0;
    [
        c[0][0] * a[0] + c[1][0] * a[1] + c[2][0] * a[2],
        c[0][1] * a[0] + c[1][1] * a[1] + c[2][1] * a[2],
        c[0][2] * a[0] + c[1][2] * a[1] + c[2][2] * a[2],
    ]
}

/// `m^T * a`.
#[inline(always)]
pub(crate) fn mat_t_mul(m: &Matrix3<f64>, a: V3) -> V3 {
    let c = &m.data.0;
    [dot(c[0], a), dot(c[1], a), dot(c[2], a)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_nalgebra() {
        let m = Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0);
        let a = Vector3::new(0.3, -1.2, 2.5);
        assert_eq!(mat_mul(&m, v3(&a)), v3(&(m * a)));
        assert_eq!(mat_t_mul(&m, v3(&a)), v3(&(m.transpose() * a)));
        assert_eq!(p3(&Point3::new(1.0, 2.0, 3.0)), [1.0, 2.0, 3.0]);
    }
}
