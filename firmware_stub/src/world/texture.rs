//! Surface appearance: albedo modulated by multi-octave 3D value noise.
//!
//! Stereo block matching with 7x7 windows at 0.4-0.6 m (0.6-0.9 mm per pixel) needs texture at the
//! scale of a few pixels, so the noise has octaves of 1.5 mm, 4 mm and 12 mm. It is evaluated in
//! object-local coordinates so the texture moves with the object, and it modulates brightness only,
//! so that colour segmentation of the targets still sees one hue.

use nalgebra::{Point3, Vector3};

/// (feature size in metres, weight) of each octave.
const OCTAVES: [(f64, f64); 3] = [(0.0015, 0.40), (0.004, 0.35), (0.012, 0.25)];

/// The weighted octave sum has a standard deviation of about 0.22; dividing by this and clamping
/// makes `contrast` the peak relative brightness change.
const NOISE_SPAN: f64 = 0.3;

/// Size of the blotches of a mottled surface (soil against foliage on the background).
const MOTTLE_SIZE: f64 = 0.035;

/// Brightness of a leaf's midrib relative to the blade.
const MIDRIB_SHADE: f64 = 0.6;

/// A pseudo-random value in [-1, 1] for one lattice point (a 64-bit finaliser over the coordinates).
fn lattice(ix: i64, iy: i64, iz: i64, salt: u64) -> f64 {
    let mut h = salt
        ^ (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (iz as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    (h >> 11) as f64 * (2.0 / (1u64 << 53) as f64) - 1.0
}

/// Smoothly interpolated lattice noise in [-1, 1] (feature size 1 in `p`'s units).
fn value_noise(p: &Vector3<f64>, salt: u64) -> f64 {
    let cell = p.map(f64::floor);
    let f = p - cell;
    let s = f.map(|x| x * x * (3.0 - 2.0 * x));
    let (ix, iy, iz) = (cell.x as i64, cell.y as i64, cell.z as i64);
    let mut acc = 0.0;
    for corner in 0..8 {
        let (dx, dy, dz) = (corner & 1, (corner >> 1) & 1, corner >> 2);
        let w = if dx == 1 { s.x } else { 1.0 - s.x }
            * if dy == 1 { s.y } else { 1.0 - s.y }
            * if dz == 1 { s.z } else { 1.0 - s.z };
        acc += w * lattice(ix + dx, iy + dy, iz + dz, salt);
    }
    acc
}

/// The octave sum, roughly zero-mean with standard deviation 0.22.
fn octaves(p: &Vector3<f64>) -> f64 {
    OCTAVES
        .iter()
        .enumerate()
        .map(|(k, &(size, weight))| weight * value_noise(&(p / size), k as u64))
        .sum()
}

/// How albedo varies across a surface, beyond the brightness noise every material has.
#[derive(Clone, Debug)]
pub(crate) enum Pattern {
    Plain,
    /// Blotches of a second colour (soil against foliage on the background).
    Mottled { other: Vector3<f64> },
    /// A leaf blade, with a darker midrib of this half-width along its local x axis.
    Leaf { midrib: f64 },
}

#[derive(Clone, Debug)]
pub(crate) struct Material {
    /// Mean linear albedo.
    pub albedo: Vector3<f64>,
    pub pattern: Pattern,
    /// Peak relative brightness change by the noise.
    pub contrast: f64,
    /// Blinn-Phong specular weight (0 for matte) and exponent.
    pub specular: f64,
    pub shininess: f64,
    /// Shifts the noise so that objects sharing a local frame do not share a texture.
    pub noise_offset: Vector3<f64>,
}

impl Material {
    /// A matte material with the standard +-35 % brightness texture.
    pub fn matte(albedo: Vector3<f64>, noise_offset: Vector3<f64>) -> Self {
        Self {
            albedo,
            pattern: Pattern::Plain,
            contrast: 0.35,
            specular: 0.0,
            shininess: 1.0,
            noise_offset,
        }
    }

    pub fn glossy(self, specular: f64, shininess: f64) -> Self {
        Self {
            specular,
            shininess,
            ..self
        }
    }

    pub fn with_pattern(self, pattern: Pattern) -> Self {
        Self { pattern, ..self }
    }

    /// Linear albedo at an object-local point.
    pub fn albedo_at(&self, local: &Point3<f64>) -> Vector3<f64> {
        let p = local.coords + self.noise_offset;
        let shade = 1.0 + self.contrast * (octaves(&p) / NOISE_SPAN).clamp(-1.0, 1.0);
        let base = match &self.pattern {
            Pattern::Plain => self.albedo,
            Pattern::Mottled { other } => {
                let m = (value_noise(&(p / MOTTLE_SIZE), 7) * 2.0 + 0.5).clamp(0.0, 1.0);
                self.albedo.lerp(other, m)
            }
            Pattern::Leaf { midrib } if local.y.abs() < *midrib => self.albedo * MIDRIB_SHADE,
            Pattern::Leaf { .. } => self.albedo,
        };
        base * shade
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_rich_at_millimetre_scale_and_keeps_hue() {
        let m = Material::matte(Vector3::new(0.72, 0.07, 0.04), Vector3::new(3.0, 5.0, 7.0));
        let samples: Vec<f64> = (0..4000)
            .map(|k| {
                let p = Point3::new(k as f64 * 0.0007, 0.0003, 0.0);
                let a = m.albedo_at(&p);
                assert!((a.y / a.x - 0.07 / 0.72).abs() < 1e-12, "hue changed");
                a.x / 0.72
            })
            .collect();
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let std = (samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / samples.len() as f64).sqrt();
        assert!((mean - 1.0).abs() < 0.05, "mean {mean}");
        assert!(std > 0.12 && std < 0.3, "std {std}");
        assert!(samples.iter().all(|s| (0.64..=1.36).contains(s)));
        // Neighbouring pixels (0.7 mm apart) differ noticeably: texture exists at matching scale.
        let mean_step =
            samples.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / (samples.len() - 1) as f64;
        assert!(mean_step > 0.03, "step {mean_step}");
    }
}
