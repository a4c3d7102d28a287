//! Random draws shared by every builder of the row (all from the one seeded ChaCha8 stream).

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;

/// A uniform value in `[lo, hi]`.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..=hi)
}

/// A uniformly random rotation (normalised Gaussian quaternion, Gaussian by Box-Muller).
pub(crate) fn random_rotation(rng: &mut ChaCha8Rng) -> Rotation3<f64> {
    let mut g = || {
        let (u1, u2) = (1.0 - rng.random::<f64>(), rng.random::<f64>());
        (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
    };
    let q = nalgebra::Quaternion::new(g(), g(), g(), g());
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

/// `axis` turned by up to `max_angle` (radians) towards a random direction.
pub(crate) fn tilted(rng: &mut ChaCha8Rng, axis: &Vector3<f64>, max_angle: f64) -> Vector3<f64> {
    let axis = axis.normalize();
    let helper = if axis.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = axis.cross(&helper).normalize();
    let e2 = axis.cross(&e1);
    let (theta, phi) = (uniform(rng, 0.0, max_angle), uniform(rng, 0.0, TAU));
    axis * theta.cos() + (e1 * phi.cos() + e2 * phi.sin()) * theta.sin()
}

/// The base-to-local map of an object whose local frame sits at `origin` with axes `axes`.
pub(crate) fn local_frame(origin: &Point3<f64>, axes: &Rotation3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(origin.coords),
        UnitQuaternion::from_rotation_matrix(axes),
    )
    .inverse()
}

/// A random shift of the noise field, so that no two objects share a texture.
pub(crate) fn noise_offset(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::from_fn(|_, _| uniform(rng, 0.0, 100.0))
}

/// A colour scaled by a random brightness within +-`spread` (same hue), for variety between objects.
pub(crate) fn vary(rng: &mut ChaCha8Rng, colour: [f64; 3], spread: f64) -> Vector3<f64> {
    Vector3::from(colour) * uniform(rng, 1.0 - spread, 1.0 + spread)
}
