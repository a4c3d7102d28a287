//! SIFT keypoints: scale-space extrema of the DoG, refined to sub-pixel and sub-scale by a quadratic
//! fit, low-contrast and edge responses rejected, and a dominant gradient orientation each (Lowe 2004,
//! Sec. 3-5).

use super::gradient::Gradient;
use super::scale_space::{Plane, ScaleSpace};
use std::f32::consts::TAU;

/// Parameters of the detector.
#[derive(Clone, Copy, Debug)]
pub struct DetectParams {
    /// Least |D(x)| of a refined extremum (image in 0..1), before division by the layers an octave
    /// (OpenCV's contrastThreshold convention; Lowe: 0.03 at s = 3).
    pub contrast: f32,
    /// Largest ratio of principal curvatures (Lowe Sec. 4.1: r = 10).
    pub edge_ratio: f32,
    /// Pixels of an octave image kept clear of its border.
    pub border: usize,
}

impl Default for DetectParams {
    fn default() -> Self {
        Self {
            contrast: 0.04,
            edge_ratio: 10.0,
            border: 3,
        }
    }
}

/// One oriented keypoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keypoint {
    /// Position in the patch, input pixels.
    pub x: f64,
    pub y: f64,
    pub octave: usize,
    /// Gaussian image of the octave nearest the keypoint's scale.
    pub layer: usize,
    /// Scale in octave pixels (sigma0 2^(layer + offset)/s).
    pub scale_octave: f32,
    /// Gradient orientation, radians, counter-clockwise with y up.
    pub angle: f32,
    /// |D| at the refined extremum.
    pub response: f32,
}

/// A refined extremum: (octave x, octave y, layer, layer offset, |D|).
type Refined = (f32, f32, usize, f32, f32);

/// Newton steps on the quadratic Taylor expansion of D around a sample (Lowe Eq. 2-3); rejects
/// points that drift away, of low contrast or on edges (Eq. 4).
fn refine(
    dog: &[Plane],
    mut x: usize,
    mut y: usize,
    mut i: usize,
    s: usize,
    p: &DetectParams,
) -> Option<Refined> {
    let (w, h) = (dog[0].width, dog[0].height);
    for _ in 0..5 {
        let (c, prev, next) = (&dog[i], &dog[i - 1], &dog[i + 1]);
        let v = c.at(x, y);
        let dx = 0.5 * (c.at(x + 1, y) - c.at(x - 1, y));
        let dy = 0.5 * (c.at(x, y + 1) - c.at(x, y - 1));
        let ds = 0.5 * (next.at(x, y) - prev.at(x, y));
        let dxx = c.at(x + 1, y) + c.at(x - 1, y) - 2.0 * v;
        let dyy = c.at(x, y + 1) + c.at(x, y - 1) - 2.0 * v;
        let dss = next.at(x, y) + prev.at(x, y) - 2.0 * v;
        let dxy = 0.25
            * (c.at(x + 1, y + 1) - c.at(x - 1, y + 1) - c.at(x + 1, y - 1) + c.at(x - 1, y - 1));
        let dxs =
            0.25 * (next.at(x + 1, y) - next.at(x - 1, y) - prev.at(x + 1, y) + prev.at(x - 1, y));
        let dys =
            0.25 * (next.at(x, y + 1) - next.at(x, y - 1) - prev.at(x, y + 1) + prev.at(x, y - 1));
        let hess = nalgebra::Matrix3::new(dxx, dxy, dxs, dxy, dyy, dys, dxs, dys, dss);
        let grad = nalgebra::Vector3::new(dx, dy, ds);
        let off = -(hess.try_inverse()? * grad);
        if off.iter().all(|o| o.abs() < 0.5) {
            let contrast = v + 0.5 * grad.dot(&off);
            if contrast.abs() * (s as f32) < p.contrast {
                return None;
            }
            let (tr, det) = (dxx + dyy, dxx * dyy - dxy * dxy);
            let r = p.edge_ratio;
            if det <= 0.0 || tr * tr * r >= (r + 1.0) * (r + 1.0) * det {
                return None;
            }
            return Some((
                x as f32 + off[0],
                y as f32 + off[1],
                i,
                off[2],
                contrast.abs(),
            ));
        }
        if off.iter().any(|o| o.abs() > 1e3) {
            return None;
        }
        let step = |v: usize, o: f32| (v as f32 + o.round()) as i64;
        let (nx, ny, ni) = (step(x, off[0]), step(y, off[1]), step(i, off[2]));
        let b = p.border as i64;
        if ni < 1 || ni > s as i64 || nx < b || ny < b || nx >= w as i64 - b || ny >= h as i64 - b {
            return None;
        }
        (x, y, i) = (nx as usize, ny as usize, ni as usize);
    }
    None
}

/// Orientations of a keypoint: peaks of the 36-bin histogram of the gradients `g` within 3 sigma
/// (sigma 1.5 times the keypoint's scale), weighted by magnitude and the Gaussian, that reach 80 % of
/// the highest, interpolated by a parabola (Lowe Sec. 5). The Gaussian is separable, so its weights
/// are a product of two tabulated rows.
fn orientations(g: &Gradient, x: f32, y: f32, scale: f32) -> Vec<f32> {
    const BINS: usize = 36;
    let sigma = 1.5 * scale;
    // Rounding of positive values: x and y lie inside the border.
    let radius = (3.0 * sigma + 0.5) as i64;
    let (cx, cy) = ((x + 0.5) as i64, (y + 0.5) as i64);
    let weight: Vec<f32> = (-radius..=radius)
        .map(|d| (-((d * d) as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    // One bin more for the angles that round up to 2 pi, folded onto bin 0 below.
    let mut hist = [0f32; BINS + 1];
    let bins_per_rad = BINS as f32 / TAU;
    // The gradient's border holds no difference: rows and columns 1..len - 1 only.
    let (y0, y1) = ((cy - radius).max(1), (cy + radius).min(g.height as i64 - 2));
    let (x0, x1) = ((cx - radius).max(1), (cx + radius).min(g.width as i64 - 2));
    for yy in y0..=y1 {
        let wy = weight[(yy - cy + radius) as usize];
        let row = yy as usize * g.width;
        for xx in x0..=x1 {
            let wgt = wy * weight[(xx - cx + radius) as usize];
            let k = row + xx as usize;
            let bin = (g.ori[k] * bins_per_rad + 0.5) as i32 as usize;
            hist[bin.min(BINS)] += wgt * g.mag[k];
        }
    }
    hist[0] += hist[BINS];
    // Smoothing by [1 4 6 4 1] / 16, circular.
    let smooth: Vec<f32> = (0..BINS)
        .map(|i| {
            let h = |k: i64| hist[(i as i64 + k).rem_euclid(BINS as i64) as usize];
            (h(-2) + h(2) + 4.0 * (h(-1) + h(1)) + 6.0 * h(0)) / 16.0
        })
        .collect();
    let max = smooth.iter().copied().fold(0.0, f32::max);
    if max <= 0.0 {
        return Vec::new();
    }
    (0..BINS)
        .filter_map(|i| {
            let (l, c, r) = (
                smooth[(i + BINS - 1) % BINS],
                smooth[i],
                smooth[(i + 1) % BINS],
            );
            if c > l && c > r && c >= 0.8 * max {
                let bin = i as f32 + 0.5 * (l - r) / (l - 2.0 * c + r);
                Some((bin / BINS as f32 * TAU).rem_euclid(TAU))
            } else {
                None
            }
        })
        .collect()
}

/// Whether the DoG sample (x, y) of `cur`, not 0, is above all 26 neighbours in its own and the
/// adjacent scales (when positive) or below all of them (when negative), Lowe Sec. 3.1. The sign
/// folds both into one test (a product by 1 or -1 is exact); the own scale rejects most samples, so
/// it goes first.
fn is_extremum(prev: &Plane, cur: &Plane, next: &Plane, x: usize, y: usize) -> bool {
    let w = cur.width;
    let i = y * w + x;
    let s = if cur.data[i] > 0.0 { 1.0 } else { -1.0 };
    let v = s * cur.data[i];
    let beaten = |p: &Plane, own: bool| {
        [i - w - 1, i - 1, i + w - 1]
            .iter()
            .enumerate()
            .all(|(k, &r)| {
                let t = &p.data[r..r + 3];
                v > s * t[0] && v > s * t[2] && ((own && k == 1) || v > s * t[1])
            })
    };
    beaten(cur, true) && beaten(prev, false) && beaten(next, false)
}

/// The columns in `x0..x1` (inside the row) of `row` where |DoG| exceeds `pre` (Lowe's pre-test,
/// half the contrast threshold) and the sample is above (when positive) or below (when negative)
/// both its neighbours in the row, the first two of the 26 comparisons of [`is_extremum`]; eight
/// samples at a time, so that the tests vectorise: most of a patch's samples fail them.
fn candidates(row: &[f32], x0: usize, x1: usize, pre: f32, out: &mut Vec<usize>) {
    let pass = |l: f32, v: f32, r: f32| {
        (v.abs() > pre) & (((v > 0.0) & (v > l) & (v > r)) | ((v < 0.0) & (v < l) & (v < r)))
    };
    out.clear();
    let mut x = x0;
    while x + 8 <= x1 {
        let s: &[f32; 10] = row[x - 1..x + 9].try_into().expect("a block");
        let hits: [bool; 8] = std::array::from_fn(|l| pass(s[l], s[l + 1], s[l + 2]));
        if hits.iter().fold(false, |a, &h| a | h) {
            out.extend((0..8).filter(|&l| hits[l]).map(|l| x + l));
        }
        x += 8;
    }
    out.extend((x..x1).filter(|&i| pass(row[i - 1], row[i], row[i + 1])));
}

/// Every oriented keypoint of the scale space whose position lies in `keep` (patch pixels, x0 y0 x1
/// y1), in scan order.
pub fn detect(ss: &ScaleSpace, p: &DetectParams, keep: [f64; 4]) -> Vec<Keypoint> {
    let s = ss.params.layers;
    let pre = 0.5 * p.contrast / s as f32;
    let mut out = Vec::new();
    for (o, dog) in ss.dog.iter().enumerate() {
        let (w, h) = (dog[0].width, dog[0].height);
        if w <= 2 * p.border || h <= 2 * p.border {
            continue;
        }
        let step = ss.octave_step(o);
        for i in 1..=s {
            let (prev, cur, next) = (&dog[i - 1], &dog[i], &dog[i + 1]);
            let mut cols = Vec::new();
            for y in p.border..h - p.border {
                candidates(
                    &cur.data[y * w..(y + 1) * w],
                    p.border,
                    w - p.border,
                    pre,
                    &mut cols,
                );
                for &x in &cols {
                    if !is_extremum(prev, cur, next, x, y) {
                        continue;
                    }
                    let Some((rx, ry, layer, ds, response)) = refine(dog, x, y, i, s, p) else {
                        continue;
                    };
                    let (px, py) = (rx as f64 * step, ry as f64 * step);
                    if px < keep[0] || py < keep[1] || px >= keep[2] || py >= keep[3] {
                        continue;
                    }
                    let scale_octave = ss.params.sigma0 * 2f32.powf((layer as f32 + ds) / s as f32);
                    for angle in orientations(ss.gradient(o, layer), rx, ry, scale_octave) {
                        out.push(Keypoint {
                            x: px,
                            y: py,
                            octave: o,
                            layer,
                            scale_octave,
                            angle,
                            response,
                        });
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::scale_space::ScaleParams;
    use super::*;

    /// A smooth random texture: blobs of seeded sizes and signs.
    pub(crate) fn texture(w: usize, h: usize, seed: u64) -> Plane {
        let mut state = seed;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f64) / (1u64 << 31) as f64
        };
        let blobs: Vec<(f64, f64, f64, f64)> = (0..w * h / 150)
            .map(|_| {
                (
                    rnd() * w as f64,
                    rnd() * h as f64,
                    1.5 + 4.0 * rnd(),
                    rnd() - 0.5,
                )
            })
            .collect();
        let mut p = Plane::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let mut v = 0.5;
                for &(bx, by, r, a) in &blobs {
                    let d2 = (x as f64 - bx).powi(2) + (y as f64 - by).powi(2);
                    if d2 < 16.0 * r * r {
                        v += a * (-d2 / (2.0 * r * r)).exp();
                    }
                }
                p.data[y * w + x] = v.clamp(0.0, 1.0) as f32;
            }
        }
        p
    }

    #[test]
    fn candidates_are_the_samples_that_pass_the_row_tests() {
        let row: Vec<f32> = (0..45)
            .map(|i| (((i * 29 + 7) % 17) as f32 - 8.0) / 100.0)
            .collect();
        let pre = 0.02;
        let mut got = Vec::new();
        candidates(&row, 3, 42, pre, &mut got);
        let want: Vec<usize> = (3..42)
            .filter(|&x| {
                let (l, v, r) = (row[x - 1], row[x], row[x + 1]);
                v.abs() > pre && ((v > l && v > r) || (v < l && v < r))
            })
            .collect();
        assert!(!want.is_empty());
        assert_eq!(got, want);
    }

    #[test]
    fn keypoints_move_with_a_shifted_image() {
        let full = texture(140, 100, 11);
        let shift = 8usize; // a multiple of every octave's step (1, 2, 4)
        let crop = |x0: usize| {
            let mut p = Plane::new(120, 100);
            for y in 0..100 {
                for x in 0..120 {
                    p.data[y * 120 + x] = full.at(x0 + x, y);
                }
            }
            p
        };
        let (a, b) = (crop(0), crop(shift));
        let params = ScaleParams::default();
        let dp = DetectParams::default();
        let keep = [20.0, 15.0, 100.0, 85.0];
        let ka = detect(&ScaleSpace::build(&a, params), &dp, keep);
        let kb = detect(
            &ScaleSpace::build(&b, params),
            &dp,
            [0.0, 0.0, 120.0, 100.0],
        );
        assert!(ka.len() >= 10, "{} keypoints", ka.len());
        // A keypoint of `a` at x is a keypoint of `b` at x - shift, to a small fraction of a pixel.
        let found = ka
            .iter()
            .filter(|k| {
                kb.iter().any(|q| {
                    (q.x + shift as f64 - k.x).abs() < 0.1
                        && (q.y - k.y).abs() < 0.1
                        && (q.angle - k.angle).abs() < 0.05
                })
            })
            .count();
        assert!(
            found as f64 >= 0.9 * ka.len() as f64,
            "{found} of {} repeated",
            ka.len()
        );
    }
}
