//! The 128-D SIFT descriptor (Lowe 2004, Sec. 6.1): gradients in a 4x4 grid of cells around the
//! keypoint, rotated to its orientation and sized by its scale (3 sigma a cell), each cell an 8-bin
//! orientation histogram filled by trilinear interpolation under a Gaussian of half the window; the
//! vector is normalised, clipped at 0.2 against non-linear illumination and normalised again.

use super::keypoints::Keypoint;
use super::scale_space::ScaleSpace;
use std::f32::consts::{SQRT_2, TAU};

/// Cells a side.
const D: usize = 4;
/// Orientation bins a cell.
const N: usize = 8;
/// The descriptor's length.
pub const LEN: usize = D * D * N;

/// A unit-length descriptor.
pub type Descriptor = [f32; LEN];

/// Radius of the window a keypoint's descriptor reads, input pixels.
#[cfg(test)]
pub fn support_radius(ss: &ScaleSpace, kp: &Keypoint) -> f64 {
    let hist_width = 3.0 * kp.scale_octave;
    (hist_width * SQRT_2 * (D as f32 + 1.0) * 0.5).round() as f64 * ss.octave_step(kp.octave)
}

/// The descriptor of a keypoint of `ss`.
pub fn describe(ss: &ScaleSpace, kp: &Keypoint) -> Descriptor {
    let img = &ss.gauss[kp.octave][kp.layer];
    let step = ss.octave_step(kp.octave);
    let (x, y) = ((kp.x / step) as f32, (kp.y / step) as f32);
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    let hist_width = 3.0 * kp.scale_octave;
    let radius = (hist_width * SQRT_2 * (D as f32 + 1.0) * 0.5).round() as i64;
    let (cos_t, sin_t) = (kp.angle.cos() / hist_width, kp.angle.sin() / hist_width);
    let exp_scale = -1.0 / (0.5 * (D * D) as f32);
    let bins_per_rad = N as f32 / TAU;
    // Cells with a border of one on each side, bins with one wrapped extra.
    let mut hist = vec![0f32; (D + 2) * (D + 2) * (N + 2)];
    for i in -radius..=radius {
        for j in -radius..=radius {
            let c_rot = j as f32 * cos_t - i as f32 * sin_t;
            let r_rot = j as f32 * sin_t + i as f32 * cos_t;
            let rbin = r_rot + D as f32 / 2.0 - 0.5;
            let cbin = c_rot + D as f32 / 2.0 - 0.5;
            if rbin <= -1.0 || rbin >= D as f32 || cbin <= -1.0 || cbin >= D as f32 {
                continue;
            }
            let (r, c) = (cy + i, cx + j);
            if r < 1 || c < 1 || r >= img.height as i64 - 1 || c >= img.width as i64 - 1 {
                continue;
            }
            let (ru, cu) = (r as usize, c as usize);
            let gx = img.at(cu + 1, ru) - img.at(cu - 1, ru);
            let gy = img.at(cu, ru - 1) - img.at(cu, ru + 1);
            let mag =
                (gx * gx + gy * gy).sqrt() * ((c_rot * c_rot + r_rot * r_rot) * exp_scale).exp();
            let obin = ((gy.atan2(gx) - kp.angle).rem_euclid(TAU)) * bins_per_rad;
            let (r0, c0, o0) = (rbin.floor(), cbin.floor(), obin.floor());
            let (dr, dc, dob) = (rbin - r0, cbin - c0, obin - o0);
            let (r0, c0, o0) = ((r0 + 1.0) as usize, (c0 + 1.0) as usize, o0 as usize % N);
            for (ri, wr) in [(0, 1.0 - dr), (1, dr)] {
                for (ci, wc) in [(0, 1.0 - dc), (1, dc)] {
                    for (oi, wo) in [(0, 1.0 - dob), (1, dob)] {
                        let idx = ((r0 + ri) * (D + 2) + c0 + ci) * (N + 2) + o0 + oi;
                        hist[idx] += mag * wr * wc * wo;
                    }
                }
            }
        }
    }
    let mut out = [0f32; LEN];
    for r in 0..D {
        for c in 0..D {
            let base = ((r + 1) * (D + 2) + c + 1) * (N + 2);
            for o in 0..N {
                out[(r * D + c) * N + o] = hist[base + o];
            }
            // The wrapped bins fold back onto the first ones.
            out[(r * D + c) * N] += hist[base + N];
            out[(r * D + c) * N + 1] += hist[base + N + 1];
        }
    }
    normalise(&mut out);
    let clip = 0.2;
    for v in out.iter_mut() {
        *v = v.min(clip);
    }
    normalise(&mut out);
    out
}

fn normalise(v: &mut Descriptor) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 1e-12 {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::keypoints::{DetectParams, detect, tests::texture};
    use super::super::scale_space::{Plane, ScaleParams};
    use super::*;

    #[test]
    fn descriptors_are_unit_clipped_and_match_their_shifted_twin() {
        let full = texture(140, 100, 5);
        let crop = |x0: usize| {
            let mut p = Plane::new(120, 100);
            for y in 0..100 {
                for x in 0..120 {
                    p.data[y * 120 + x] = full.at(x0 + x, y);
                }
            }
            p
        };
        let params = ScaleParams::default();
        let (sa, sb) = (
            ScaleSpace::build(&crop(0), params),
            ScaleSpace::build(&crop(8), params),
        );
        let dp = DetectParams::default();
        let ka = detect(&sa, &dp, [20.0, 15.0, 100.0, 85.0]);
        let kb = detect(&sb, &dp, [0.0, 0.0, 120.0, 100.0]);
        let mut checked = 0;
        for k in &ka {
            let da = describe(&sa, k);
            // Only twins whose whole window lies inside both crops read the same pixels.
            let r = support_radius(&sa, k);
            let inside =
                k.x - 8.0 - r >= 1.0 && k.x + r <= 119.0 && k.y - r >= 1.0 && k.y + r <= 99.0;
            let n: f32 = da.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4);
            // After the second normalisation no bin is far above the clip.
            assert!(da.iter().all(|&x| x <= 0.35));
            if !inside {
                continue;
            }
            if let Some(q) = kb.iter().find(|q| {
                (q.x + 8.0 - k.x).abs() < 0.1
                    && (q.y - k.y).abs() < 0.1
                    && (q.angle - k.angle).abs() < 0.05
            }) {
                let d2 = |b: &Descriptor| -> f32 {
                    da.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
                };
                let dist = d2(&describe(&sb, q));
                assert!(dist < 0.02, "twin descriptors differ by {dist}");
                // The twin is the nearest of all the shifted image's descriptors.
                let nearest = kb
                    .iter()
                    .map(|o| d2(&describe(&sb, o)))
                    .fold(f32::INFINITY, f32::min);
                assert!(dist <= nearest, "{dist} > {nearest}");
                checked += 1;
            }
        }
        assert!(checked >= 5, "{checked} twins");
    }
}
