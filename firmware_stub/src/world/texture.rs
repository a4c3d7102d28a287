//! Surface appearance: albedo modulated by multi-octave 3D value noise.
//!
//! Stereo block matching with 7x7 windows at 0.4-0.6 m (0.6-0.9 mm per pixel) needs texture at the
//! scale of a few pixels, so the noise has octaves of 1.5 mm, 4 mm and 12 mm. It is evaluated in
//! object-local coordinates so the texture moves with the object, and it modulates brightness only,
//! so that colour segmentation of the targets still sees one hue.

use super::linalg::{V3, add, mat_mul, scale, v3};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::sync::LazyLock;

/// (feature size in metres, weight) of each octave.
const OCTAVES: [(f64, f64); 3] = [(0.0015, 0.40), (0.004, 0.35), (0.012, 0.25)];

/// The weighted octave sum has a standard deviation of about 0.22; dividing by this and clamping
/// makes `contrast` the peak relative brightness change.
const NOISE_SPAN: f64 = 0.3;

/// Feature sizes of the two octaves of blotches on a mottled surface (soil against foliage).
const MOTTLE_SIZES: [f64; 2] = [0.040, 0.015];

/// Decorrelates the lattice values of the octaves.
const SALTS: [u32; 5] = [
    0x243F_6A88,
    0x85A3_08D3,
    0x1319_8A2E,
    0x0370_7344,
    0xA409_3822,
];

/// A fixed, different rotation of the noise domain per octave, so that the lattice of one octave
/// does not line up with the next or with the object's axes (which would show as blocky texture).
static OCTAVE_ROTATIONS: LazyLock<[Matrix3<f64>; 5]> = LazyLock::new(|| {
    std::array::from_fn(|k| {
        let k = k as f64 + 1.0;
        *Rotation3::from_euler_angles(0.71 * k, 1.13 * k, 0.37 * k).matrix()
    })
});

/// Brightness of a leaf's midrib relative to the blade.
const MIDRIB_SHADE: f64 = 0.6;

/// Per-axis multipliers of the lattice hash.
const HASH_AXES: [u32; 3] = [0x9E37_79B9, 0x85EB_CA6B, 0xC2B2_AE35];

/// A pseudo-random value in [-1, 1] from a lattice point's combined axis hashes (a 32-bit
/// finaliser: the texture needs no more than that, and it is the renderer's innermost loop).
#[inline(always)]
fn lattice(mut h: u32) -> f64 {
    h ^= h >> 16;
    h = h.wrapping_mul(0x7FEB_352D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846C_A68B);
    h ^= h >> 16;
    h as f64 * (2.0 / u32::MAX as f64) - 1.0
}

/// Floor as an integer, without a libm call (the inputs are far inside the i64 range).
#[inline(always)]
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x { i - 1 } else { i }
}

#[inline(always)]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

#[inline(always)]
fn smoothstep(f: f64) -> f64 {
    f * f * (3.0 - 2.0 * f)
}

/// Smoothly interpolated lattice noise in [-1, 1] (feature size 1 in `p`'s units). Written out
/// without loops or closures, which test builds would not inline.
#[inline(always)]
fn value_noise(p: V3, salt: u32) -> f64 {
    let (ix, iy, iz) = (floor_i64(p[0]), floor_i64(p[1]), floor_i64(p[2]));
    let sx = smoothstep(p[0] - ix as f64);
    let sy = smoothstep(p[1] - iy as f64);
    let sz = smoothstep(p[2] - iz as f64);
    let [kx, ky, kz] = HASH_AXES;
    // Axis hashes of the cell's two lattice planes per axis; (i + 1) k = i k + k.
    let (hx, hy, hz) = (
        (ix as u32).wrapping_mul(kx),
        (iy as u32).wrapping_mul(ky),
        (iz as u32).wrapping_mul(kz),
    );
    let (x0, x1) = (hx ^ salt, hx.wrapping_add(kx) ^ salt);
    let (y0, y1) = (hy, hy.wrapping_add(ky));
    let (z0, z1) = (hz, hz.wrapping_add(kz));
    let near = lerp(
        lerp(lattice(x0 ^ y0 ^ z0), lattice(x1 ^ y0 ^ z0), sx),
        lerp(lattice(x0 ^ y1 ^ z0), lattice(x1 ^ y1 ^ z0), sx),
        sy,
    );
    let far = lerp(
        lerp(lattice(x0 ^ y0 ^ z1), lattice(x1 ^ y0 ^ z1), sx),
        lerp(lattice(x0 ^ y1 ^ z1), lattice(x1 ^ y1 ^ z1), sx),
        sy,
    );
    lerp(near, far, sz)
}

/// Octave `k` of the noise, in its own rotated and scaled domain.
#[inline(always)]
fn octave(p: V3, k: usize, size: f64) -> f64 {
    value_noise(
        scale(mat_mul(&OCTAVE_ROTATIONS[k], p), 1.0 / size),
        SALTS[k],
    )
}

/// The octave sum, roughly zero-mean with standard deviation 0.22.
fn octaves(p: V3) -> f64 {
    let [(s0, w0), (s1, w1), (s2, w2)] = OCTAVES;
    w0 * octave(p, 0, s0) + w1 * octave(p, 1, s1) + w2 * octave(p, 2, s2)
}

/// Blotch weight in [0, 1] of a mottled surface, with soft edges and about even shares.
fn mottle(p: V3) -> f64 {
    let n = 0.7 * octave(p, 3, MOTTLE_SIZES[0]) + 0.3 * octave(p, 4, MOTTLE_SIZES[1]);
    (n * 2.5 + 0.5).clamp(0.0, 1.0)
}

/// How albedo varies across a surface, beyond the brightness noise every material has.
#[derive(Clone, Debug)]
pub(crate) enum Pattern {
    Plain,
    /// Blotches of a second colour (soil against foliage on the background).
    Mottled {
        other: V3,
    },
    /// A leaf blade, with a darker midrib of this half-width along its local x axis.
    Leaf {
        midrib: f64,
    },
    /// A calibration chessboard, in the board's own coordinates.
    Checker(super::board::Chessboard),
    /// A fruit not yet fully ripe (the shifted row): the albedo turns into `other` towards local +z
    /// (the stem end), smoothly over `width` metres about the local height `from`.
    Ripening {
        other: V3,
        from: f64,
        width: f64,
    },
}

#[derive(Clone, Debug)]
pub(crate) struct Material {
    /// Mean linear albedo.
    pub albedo: V3,
    pub pattern: Pattern,
    /// Peak relative brightness change by the noise.
    pub contrast: f64,
    /// Blinn-Phong specular weight (0 for matte) and exponent.
    pub specular: f64,
    pub shininess: f64,
    /// Shifts the noise so that objects sharing a local frame do not share a texture.
    pub noise_offset: V3,
}

impl Material {
    /// A matte material with the standard +-35 % brightness texture.
    pub fn matte(albedo: Vector3<f64>, noise_offset: Vector3<f64>) -> Self {
        Self {
            albedo: v3(&albedo),
            pattern: Pattern::Plain,
            contrast: 0.35,
            specular: 0.0,
            shininess: 1.0,
            noise_offset: v3(&noise_offset),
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
    pub fn albedo_at(&self, local: V3) -> V3 {
        let p = add(local, self.noise_offset);
        let shade = 1.0 + self.contrast * (octaves(p) / NOISE_SPAN).clamp(-1.0, 1.0);
        let base = match &self.pattern {
            Pattern::Plain => self.albedo,
            Pattern::Mottled { other } => {
                let m = mottle(p);
                add(scale(self.albedo, 1.0 - m), scale(*other, m))
            }
            Pattern::Leaf { midrib } if local[1].abs() < *midrib => {
                scale(self.albedo, MIDRIB_SHADE)
            }
            Pattern::Leaf { .. } => self.albedo,
            Pattern::Checker(board) => scale(self.albedo, board.albedo(local[0], local[1])),
            Pattern::Ripening { other, from, width } => {
                let m = smoothstep(((local[2] - from) / width + 0.5).clamp(0.0, 1.0));
                add(scale(self.albedo, 1.0 - m), scale(*other, m))
            }
        };
        scale(base, shade)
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
                let a = m.albedo_at([k as f64 * 0.0007, 0.0003, 0.0]);
                assert!((a[1] / a[0] - 0.07 / 0.72).abs() < 1e-12, "hue changed");
                a[0] / 0.72
            })
            .collect();
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let std =
            (samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / samples.len() as f64).sqrt();
        assert!((mean - 1.0).abs() < 0.05, "mean {mean}");
        assert!(std > 0.12 && std < 0.3, "std {std}");
        assert!(samples.iter().all(|s| (0.64..=1.36).contains(s)));
        // Neighbouring pixels (0.7 mm apart) differ noticeably: texture exists at matching scale.
        let mean_step = samples.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>()
            / (samples.len() - 1) as f64;
        assert!(mean_step > 0.03, "step {mean_step}");
    }
}
