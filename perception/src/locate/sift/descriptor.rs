//! The 128-D SIFT descriptor (Lowe 2004, Sec. 6.1): gradients in a 4x4 grid of cells around the
//! keypoint, rotated to its orientation and sized by its scale (3 sigma a cell), each cell an 8-bin
//! orientation histogram filled by trilinear interpolation under a Gaussian of half the window; the
//! vector is normalised, clipped at 0.2 against non-linear illumination and normalised again.

use super::keypoints::Keypoint;
use super::scale_space::ScaleSpace;
use multiversion::multiversion;
use std::f32::consts::{SQRT_2, TAU};

/// Cells a side.
const D: usize = 4;
/// Orientation bins a cell.
const N: usize = 8;
/// The descriptor's length.
pub const LEN: usize = D * D * N;

/// The histogram with a border cell on each side and two wrapped orientation bins.
const HIST: usize = (D + 2) * (D + 2) * (N + 2);

/// A unit-length descriptor.
pub type Descriptor = [f32; LEN];

/// Radius of the window a keypoint's descriptor reads, input pixels.
#[cfg(test)]
pub fn support_radius(ss: &ScaleSpace, kp: &Keypoint) -> f64 {
    let hist_width = 3.0 * kp.scale_octave;
    (hist_width * SQRT_2 * (D as f32 + 1.0) * 0.5).round() as f64 * ss.octave_step(kp.octave)
}

/// The descriptors of keypoints of `ss`, in their order. Compiled for AVX2 and AVX-512 as well,
/// chosen at run time (see [`super`]); the buffers of a window's rows are reused from one keypoint
/// to the next.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub fn describe_all(ss: &ScaleSpace, kps: &[Keypoint]) -> Vec<Descriptor> {
    let mut window = Window::default();
    kps.iter().map(|kp| describe(ss, kp, &mut window)).collect()
}

/// The buffers of a keypoint's window: its rows' samples and its Gaussian weight table.
#[derive(Default)]
struct Window {
    votes: RowVotes,
    weight: Vec<f32>,
}

/// The descriptor of a keypoint of `ss`, from the precomputed gradients of its Gaussian image. The
/// window's Gaussian depends on the distance from the keypoint only, which the rotation keeps, so
/// its weight is a product of two tabulated rows (`window.weight`). Each row of the window goes in
/// two passes (`window.votes`), as in OpenCV's `calcSIFTDescriptor`: the samples' bins and weights
/// first (no dependency between samples, so it vectorises), then the trilinear votes.
#[inline(always)]
fn describe(ss: &ScaleSpace, kp: &Keypoint, window: &mut Window) -> Descriptor {
    let g = ss.gradient(kp.octave, kp.layer);
    let step = ss.octave_step(kp.octave);
    let (x, y) = ((kp.x / step) as f32, (kp.y / step) as f32);
    // Rounding of positive values: keypoints lie inside the octave's border.
    let (cx, cy) = ((x + 0.5) as i64, (y + 0.5) as i64);
    let hist_width = 3.0 * kp.scale_octave;
    let radius = (hist_width * SQRT_2 * (D as f32 + 1.0) * 0.5 + 0.5) as i64;
    let (cos_t, sin_t) = (kp.angle.cos() / hist_width, kp.angle.sin() / hist_width);
    let exp_scale = -1.0 / (0.5 * (D * D) as f32);
    let Window {
        votes: row_votes,
        weight,
    } = window;
    weight.clear();
    weight.extend(
        (-radius..=radius).map(|d| ((d * d) as f32 / (hist_width * hist_width) * exp_scale).exp()),
    );
    let bins_per_rad = N as f32 / TAU;
    // Cells with a border of one on each side, bins with one wrapped extra.
    let mut hist = [0f32; HIST];
    // The gradient's border holds no difference: rows and columns 1..len - 1 only.
    let (i0, i1) = (
        (1 - cy).max(-radius),
        (g.height as i64 - 2 - cy).min(radius),
    );
    let (j0, j1) = ((1 - cx).max(-radius), (g.width as i64 - 2 - cx).min(radius));
    row_votes.reserve((2 * radius + 1) as usize);
    for i in i0..=i1 {
        // Bins of the samples, shifted by one cell: positive inside the window, where truncation
        // floors.
        let r_at0 = i as f32 * cos_t + D as f32 / 2.0 + 0.5;
        let c_at0 = -(i as f32) * sin_t + D as f32 / 2.0 + 0.5;
        // The columns of this row inside the rotated window (the test of each sample stays).
        let (mut lo, mut hi) = (j0 as f32, j1 as f32);
        for (slope, at0) in [(sin_t, r_at0), (cos_t, c_at0)] {
            if slope.abs() < 1e-9 {
                continue;
            }
            let (a, b) = (-at0 / slope, (D as f32 + 1.0 - at0) / slope);
            lo = lo.max(a.min(b).floor());
            hi = hi.min(a.max(b).ceil());
        }
        if lo > hi {
            continue;
        }
        let (lo, hi) = (lo as i64, hi as i64);
        let row = (cy + i) as usize * g.width;
        let k0 = row + (cx + lo) as usize;
        let n = (hi - lo + 1) as usize;
        let w0 = (lo + radius) as usize;
        row_votes.fill(
            &g.mag[k0..k0 + n],
            &g.ori[k0..k0 + n],
            &weight[w0..w0 + n],
            weight[(i + radius) as usize],
            [lo as f32, sin_t, r_at0, cos_t, c_at0],
            kp.angle,
            bins_per_rad,
        );
        row_votes.cast(&mut hist);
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

/// The samples of one row of a descriptor's window, one array a quantity (so that filling them
/// vectorises): cell row, column and orientation bin (integer parts, rows and columns shifted by
/// one cell), their fractions, and the weighted magnitude (0 outside the window).
#[derive(Default)]
struct RowVotes {
    len: usize,
    r0: Vec<i32>,
    c0: Vec<i32>,
    o0: Vec<i32>,
    dr: Vec<f32>,
    dc: Vec<f32>,
    dob: Vec<f32>,
    mag: Vec<f32>,
}

impl RowVotes {
    /// Room for rows of `cap` samples.
    fn reserve(&mut self, cap: usize) {
        if self.mag.len() < cap {
            for v in [&mut self.r0, &mut self.c0, &mut self.o0] {
                v.resize(cap, 0);
            }
            for v in [&mut self.dr, &mut self.dc, &mut self.dob, &mut self.mag] {
                v.resize(cap, 0.0);
            }
        }
    }

    /// The samples `j = lo, lo + 1, ...` of a row, at rbin = j sin + r_at0, cbin = j cos + c_at0
    /// (`line` holds lo, sin, r_at0, cos, c_at0), with gradients `mag`, `ori` and column weights
    /// `wj` (row weight `wi`).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn fill(
        &mut self,
        mag: &[f32],
        ori: &[f32],
        wj: &[f32],
        wi: f32,
        line: [f32; 5],
        angle: f32,
        bins_per_rad: f32,
    ) {
        let [lo, sin_t, r_at0, cos_t, c_at0] = line;
        let n = mag.len();
        self.len = n;
        let (ori, wj) = (&ori[..n], &wj[..n]);
        let (r0s, c0s, o0s) = (&mut self.r0[..n], &mut self.c0[..n], &mut self.o0[..n]);
        let (drs, dcs, dobs) = (&mut self.dr[..n], &mut self.dc[..n], &mut self.dob[..n]);
        let out = &mut self.mag[..n];
        let top = D as f32 + 1.0;
        for t in 0..n {
            let j = lo + t as f32;
            let rbin = j * sin_t + r_at0;
            let cbin = j * cos_t + c_at0;
            let inside = (rbin > 0.0) & (rbin < top) & (cbin > 0.0) & (cbin < top);
            let mut rel = ori[t] - angle;
            if rel < 0.0 {
                rel += TAU;
            }
            let obin = rel * bins_per_rad;
            let ((r0, dr), (c0, dc), (o0, dob)) = (floor(rbin), floor(cbin), floor(obin));
            // Outside the window the cells are clamped (their vote is 0).
            (r0s[t], c0s[t], o0s[t]) = (r0.clamp(0, D as i32), c0.clamp(0, D as i32), o0);
            (drs[t], dcs[t], dobs[t]) = (dr, dc, dob);
            out[t] = if inside { mag[t] * wi * wj[t] } else { 0.0 };
        }
    }

    /// The trilinear votes of the row's samples into `hist`.
    #[inline(always)]
    fn cast(&self, hist: &mut [f32; HIST]) {
        const ROW: usize = (D + 2) * (N + 2);
        let n = self.len;
        for t in 0..n {
            let (m, dr, dc, dob) = (self.mag[t], self.dr[t], self.dc[t], self.dob[t]);
            let o0 = self.o0[t] as usize % N;
            let base = (self.r0[t] as usize * (D + 2) + self.c0[t] as usize) * (N + 2) + o0;
            let h = &mut hist[base..base + ROW + N + 4];
            let (v1, v0) = (m * dr, m - m * dr);
            let (v11, v10) = (v1 * dc, v1 - v1 * dc);
            let (v01, v00) = (v0 * dc, v0 - v0 * dc);
            for (off, v) in [(0, v00), (N + 2, v01), (ROW, v10), (ROW + N + 2, v11)] {
                h[off] += v - v * dob;
                h[off + 1] += v * dob;
            }
        }
    }
}

/// The integer part and the fraction of `v`, |v| < 2^22, by the rounding of the float adder (so
/// that a row of samples vectorises, which a float-to-integer cast prevents): `v - 0.5` plus 1.5
/// 2^23 rounds to an integer whose bits, less those of 1.5 2^23, are that integer. An integral v
/// may come out one lower with fraction 1, a vote the trilinear interpolation cannot tell apart.
#[inline(always)]
fn floor(v: f32) -> (i32, f32) {
    const MAGIC: f32 = 12_582_912.0;
    let t = (v - 0.5) + MAGIC;
    let i = t.to_bits() as i32 - MAGIC.to_bits() as i32;
    (i, v - (t - MAGIC))
}

#[inline(always)]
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

    /// The descriptor of one keypoint.
    fn one(ss: &ScaleSpace, kp: &Keypoint) -> Descriptor {
        describe_all(ss, std::slice::from_ref(kp))[0]
    }

    /// Lowe's descriptor sampled the direct way (every window sample tested, the Gaussian and the
    /// bins from their formulas), on the same gradients.
    fn reference(ss: &ScaleSpace, kp: &Keypoint) -> Descriptor {
        let g = ss.gradient(kp.octave, kp.layer);
        let step = ss.octave_step(kp.octave);
        let (x, y) = ((kp.x / step) as f32, (kp.y / step) as f32);
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        let hw = 3.0 * kp.scale_octave;
        let radius = (hw * SQRT_2 * (D as f32 + 1.0) * 0.5).round() as i64;
        let (cos_t, sin_t) = (kp.angle.cos() / hw, kp.angle.sin() / hw);
        let mut hist = vec![0f32; HIST];
        for i in -radius..=radius {
            for j in -radius..=radius {
                let c_rot = j as f32 * cos_t - i as f32 * sin_t;
                let r_rot = j as f32 * sin_t + i as f32 * cos_t;
                let (rbin, cbin) = (r_rot + 1.5, c_rot + 1.5);
                let (r, c) = (cy + i, cx + j);
                if rbin <= -1.0 || rbin >= D as f32 || cbin <= -1.0 || cbin >= D as f32 {
                    continue;
                }
                if r < 1 || c < 1 || r >= g.height as i64 - 1 || c >= g.width as i64 - 1 {
                    continue;
                }
                let k = r as usize * g.width + c as usize;
                let wgt = (-(c_rot * c_rot + r_rot * r_rot) / 8.0).exp();
                let obin = (g.ori[k] - kp.angle).rem_euclid(TAU) * N as f32 / TAU;
                let (r0, c0, o0) = (rbin.floor(), cbin.floor(), obin.floor());
                let (dr, dc, dob) = (rbin - r0, cbin - c0, obin - o0);
                for (ri, wr) in [(0, 1.0 - dr), (1, dr)] {
                    for (ci, wc) in [(0, 1.0 - dc), (1, dc)] {
                        for (oi, wo) in [(0, 1.0 - dob), (1, dob)] {
                            let rr = (r0 as i64 + 1 + ri) as usize;
                            let cc = (c0 as i64 + 1 + ci) as usize;
                            let oo = (o0 as usize % N) + oi;
                            hist[(rr * (D + 2) + cc) * (N + 2) + oo] +=
                                g.mag[k] * wgt * wr * wc * wo;
                        }
                    }
                }
            }
        }
        let mut out = [0f32; LEN];
        for r in 0..D {
            for c in 0..D {
                let base = ((r + 1) * (D + 2) + c + 1) * (N + 2);
                for o in 0..N + 2 {
                    out[(r * D + c) * N + o % N] += hist[base + o];
                }
            }
        }
        normalise(&mut out);
        for v in out.iter_mut() {
            *v = v.min(0.2);
        }
        normalise(&mut out);
        out
    }

    #[test]
    fn the_two_pass_descriptor_is_lowes() {
        let ss = ScaleSpace::build(&texture(90, 70, 3), ScaleParams::default());
        let kps = detect(&ss, &DetectParams::default(), [0.0, 0.0, 90.0, 70.0]);
        assert!(kps.len() >= 10, "{} keypoints", kps.len());
        for k in &kps {
            let (a, b) = (one(&ss, k), reference(&ss, k));
            let d: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum();
            assert!(d < 1e-8, "{k:?}: {d}");
        }
    }

    #[test]
    fn floor_splits_a_value_into_its_cell_and_fraction() {
        for k in 0..20_000 {
            let v = -1.5 + k as f32 * 0.000_73;
            let (i, f) = floor(v);
            assert!((i as f32 + f - v).abs() < 1e-6, "{v}: {i} {f}");
            let integral = v == v.floor();
            assert!(
                (i as f32 == v.floor() && (0.0..1.0).contains(&f))
                    || (integral && i as f32 == v - 1.0 && f == 1.0),
                "{v}: {i} {f}"
            );
        }
        assert_eq!(floor(3.0).0 as f32 + floor(3.0).1, 3.0);
    }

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
            let da = one(&sa, k);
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
                let dist = d2(&one(&sb, q));
                assert!(dist < 0.02, "twin descriptors differ by {dist}");
                // The twin is the nearest of all the shifted image's descriptors.
                let nearest = kb
                    .iter()
                    .map(|o| d2(&one(&sb, o)))
                    .fold(f32::INFINITY, f32::min);
                assert!(dist <= nearest, "{dist} > {nearest}");
                checked += 1;
            }
        }
        assert!(checked >= 5, "{checked} twins");
    }
}
