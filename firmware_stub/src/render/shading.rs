//! Light transport kept simple: Lambert under a directional sun with hard shadows plus a sky
//! ambient, Blinn-Phong highlights on glossy fruit; then gamma encoding and Gaussian sensor noise.

use crate::world::Light;
use crate::world::linalg::{V3, add, axpy, dot, normalize, scale, v3};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Direction the sunlight travels: down, away from the camera (+x) and to its right (-y), i.e. the
/// sun stands high behind the camera's left shoulder.
fn sun_travel() -> Vector3<f64> {
    Vector3::new(0.5, -0.3, -0.8).normalize()
}

/// Radiance of rays that leave the scene (only possible when no wall is behind).
pub(crate) const SKY: V3 = [0.55, 0.62, 0.72];

#[derive(Clone, Copy, Debug)]
pub(crate) struct Lighting {
    /// Unit direction towards the sun; `None` in shade.
    pub to_sun: Option<V3>,
    sun: f64,
    ambient: f64,
}

impl Lighting {
    pub fn of(light: Light) -> Self {
        match light {
            Light::Sun => Self {
                to_sun: Some(v3(&-sun_travel())),
                sun: 0.95,
                ambient: 0.28,
            },
            // Brighter ambient than under the sun, but dimmer overall than a sunlit surface.
            Light::Shade => Self {
                to_sun: None,
                sun: 0.0,
                ambient: 0.50,
            },
        }
    }

    /// Linear radiance towards the viewer of a surface with `albedo`, unit `normal` facing the
    /// viewer, unit `to_viewer`, and whether the sun reaches the point (`sunlit`).
    #[inline(always)]
    pub fn shade(
        &self,
        albedo: V3,
        specular: f64,
        shininess: f64,
        normal: V3,
        to_viewer: V3,
        sunlit: bool,
    ) -> V3 {
        // Sky light comes mostly from above.
        let mut out = scale(albedo, self.ambient * (0.7 + 0.3 * normal[2]));
        if let (Some(l), true) = (self.to_sun, sunlit) {
            let cos = dot(normal, l);
            if cos > 0.0 {
                out = axpy(out, albedo, self.sun * cos);
                if specular > 0.0 {
                    let half = normalize(add(l, to_viewer));
                    let s = self.sun * specular * dot(normal, half).max(0.0).powf(shininess);
                    out = add(out, [s; 3]);
                }
            }
        }
        out
    }
}

/// Linear radiance to an 8-bit value (gamma 1/2.2, clipped), before noise and rounding.
pub(crate) fn encode(linear: f64) -> f64 {
    255.0 * linear.clamp(0.0, 1.0).powf(1.0 / 2.2)
}

/// Gaussian sensor noise for one image row. Each row has its own generator derived from the frame
/// seed, the camera and the row, so the result does not depend on how rows are scheduled.
pub(crate) struct SensorNoise {
    rng: ChaCha8Rng,
    sigma: f64,
    spare: Option<f64>,
}

impl SensorNoise {
    pub fn for_row(seed: u64, camera: u64, row: u32, sigma: f64) -> Self {
        let key = seed
            ^ camera.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (row as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
        Self {
            rng: ChaCha8Rng::seed_from_u64(key),
            sigma,
            spare: None,
        }
    }

    /// The next noise value in 8-bit units (Box-Muller, both outputs used).
    pub fn next(&mut self) -> f64 {
        if self.sigma == 0.0 {
            return 0.0;
        }
        if let Some(z) = self.spare.take() {
            return z * self.sigma;
        }
        let (u1, u2) = (1.0 - self.rng.random::<f64>(), self.rng.random::<f64>());
        let r = (-2.0 * u1.ln()).sqrt();
        let phi = std::f64::consts::TAU * u2;
        self.spare = Some(r * phi.sin());
        r * phi.cos() * self.sigma
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_requested_sigma_and_depends_on_row() {
        let mut n = SensorNoise::for_row(5, 0, 10, 1.5);
        let xs: Vec<f64> = (0..20000).map(|_| n.next()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(
            mean.abs() < 0.05 && (sd - 1.5).abs() < 0.05,
            "mean {mean} sd {sd}"
        );
        let mut other = SensorNoise::for_row(5, 0, 11, 1.5);
        assert_ne!(xs[0], other.next());
    }

    #[test]
    fn shade_is_dimmer_than_sun_and_highlights_need_sun() {
        let albedo = [0.5; 3];
        let up = normalize([-0.5, 0.3, 0.8]);
        let view = [-1.0, 0.0, 0.0];
        let sun = Lighting::of(Light::Sun).shade(albedo, 0.5, 60.0, up, view, true);
        let shadowed = Lighting::of(Light::Sun).shade(albedo, 0.5, 60.0, up, view, false);
        let shade = Lighting::of(Light::Shade).shade(albedo, 0.5, 60.0, up, view, true);
        assert!(sun[0] > shade[0] && shade[0] > shadowed[0]);
    }
}
