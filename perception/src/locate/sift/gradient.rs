//! Gradient magnitude and orientation of a Gaussian image, "precomputed using pixel differences"
//! once per sample (Lowe 2004, Sec. 5) and shared by orientation assignment and the descriptor,
//! which otherwise take them again for every keypoint whose window covers the sample (a box's
//! keypoints' windows overlap many times over).
//!
//! The orientation comes from a polynomial arctangent ([`angle`]) rather than `atan2`: a degree-9
//! odd minimax fit of atan on [0, 1] (coefficients fitted here by iteratively reweighted least
//! squares), 1.1e-5 rad from atan in exact arithmetic and within 2e-5 rad of `atan2` in f32 (test
//! below), far inside the 10 degree bins of the orientation histogram and the 45 degree bins of
//! the descriptor; OpenCV's SIFT uses a coarser polynomial (`fastAtan2`) the same way. Written
//! branch-free, so that a row vectorises.

use super::scale_space::Plane;
use multiversion::multiversion;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// atan2(y, x) in [0, 2 pi], radians (2 pi only by rounding, for y a tiny negative).
#[inline(always)]
pub fn angle(y: f32, x: f32) -> f32 {
    const C: [f32; 5] = [
        0.999_866_3,
        -0.330_304_77,
        0.180_159_24,
        -0.085_156_27,
        0.020_845_07,
    ];
    let (ax, ay) = (x.abs(), y.abs());
    let z = ax.min(ay) / ax.max(ay).max(f32::MIN_POSITIVE);
    let z2 = z * z;
    let a = z * (C[0] + z2 * (C[1] + z2 * (C[2] + z2 * (C[3] + z2 * C[4]))));
    let a = if ay > ax { FRAC_PI_2 - a } else { a };
    let a = if x < 0.0 { PI - a } else { a };
    if y < 0.0 { TAU - a } else { a }
}

/// Per-pixel gradient of a Gaussian image: central differences, y up (as Lowe's m and theta);
/// the one-pixel border, where a difference would leave the image, holds magnitude 0.
pub struct Gradient {
    pub width: usize,
    pub height: usize,
    /// sqrt(gx^2 + gy^2).
    pub mag: Vec<f32>,
    /// atan2(gy, gx) in [0, 2 pi].
    pub ori: Vec<f32>,
}

impl Gradient {
    pub fn of(img: &Plane) -> Gradient {
        let (w, h) = (img.width, img.height);
        let mut mag = vec![0f32; w * h];
        let mut ori = vec![0f32; w * h];
        if w >= 3 && h >= 3 {
            for y in 1..h - 1 {
                gradient_row(
                    [
                        &img.data[(y - 1) * w..y * w],
                        &img.data[y * w..(y + 1) * w],
                        &img.data[(y + 1) * w..(y + 2) * w],
                    ],
                    &mut mag[y * w + 1..(y + 1) * w - 1],
                    &mut ori[y * w + 1..(y + 1) * w - 1],
                );
            }
        }
        Gradient {
            width: w,
            height: h,
            mag,
            ori,
        }
    }
}

/// The magnitudes and orientations of the inner samples of the middle one of three rows (`up`,
/// `row`, `down`). Compiled for AVX2 and AVX-512 as well, chosen at run time (see [`super`]).
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
fn gradient_row([up, row, down]: [&[f32]; 3], m: &mut [f32], o: &mut [f32]) {
    let n = m.len();
    let (up, row, down, o) = (&up[1..n + 1], &row[..n + 2], &down[1..n + 1], &mut o[..n]);
    for x in 0..n {
        let gx = row[x + 2] - row[x];
        let gy = up[x] - down[x];
        m[x] = (gx * gx + gy * gy).sqrt();
        o[x] = angle(gy, gx);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_polynomial_arctangent_stays_within_its_bound_all_round() {
        let mut worst = 0f32;
        for k in 0..100_000 {
            let t = k as f32 / 100_000.0 * TAU;
            for r in [1e-3f32, 1.0, 37.0] {
                let (y, x) = (r * t.sin(), r * t.cos());
                let exact = y.atan2(x).rem_euclid(TAU);
                let mut e = (angle(y, x) - exact).abs();
                e = e.min(TAU - e); // 0 and 2 pi are one direction
                worst = worst.max(e);
            }
        }
        assert!(worst < 2e-5, "{worst}");
        assert_eq!(angle(0.0, 0.0), 0.0);
        assert!((angle(1.0, 0.0) - FRAC_PI_2).abs() < 1e-6);
        assert!((angle(0.0, -1.0) - PI).abs() < 1e-6);
        assert!((angle(-1.0, 0.0) - 3.0 * FRAC_PI_2).abs() < 1e-6);
    }

    #[test]
    fn the_maps_hold_the_central_differences() {
        let mut p = Plane::new(5, 4);
        for (i, v) in p.data.iter_mut().enumerate() {
            *v = ((i * 7) % 11) as f32 / 10.0;
        }
        let g = Gradient::of(&p);
        for y in 0..4 {
            for x in 0..5 {
                let i = y * 5 + x;
                if x == 0 || y == 0 || x == 4 || y == 3 {
                    assert_eq!(g.mag[i], 0.0);
                    continue;
                }
                let gx = p.at(x + 1, y) - p.at(x - 1, y);
                let gy = p.at(x, y - 1) - p.at(x, y + 1);
                assert!((g.mag[i] - gx.hypot(gy)).abs() < 1e-6);
                if g.mag[i] > 0.0 {
                    let e = (g.ori[i] - gy.atan2(gx).rem_euclid(TAU)).abs();
                    assert!(e.min(TAU - e) < 2e-5);
                }
            }
        }
    }
}
