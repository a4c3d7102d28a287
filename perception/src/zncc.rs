//! Zero-mean normalised cross-correlation along rectified rows, with sub-pixel refinement.
//!
//! ZNCC is invariant to gain and offset between the two cameras (exposure, vignetting), which plain
//! SAD is not. The integer peak is refined by a parabola through the scores at d-1, d, d+1.

use image::RgbImage;

/// A grey image, f32, row-major.
#[derive(Clone, Debug)]
pub struct Gray {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Gray {
    /// Both images of a stereo pair in grey, converted side by side.
    pub fn pair(left: &RgbImage, right: &RgbImage) -> (Self, Self) {
        rayon::join(|| Self::from_rgb(left), || Self::from_rgb(right))
    }

    /// Luma (Rec. 601 weights) of an RGB image.
    pub fn from_rgb(img: &RgbImage) -> Self {
        let data = img
            .pixels()
            .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
            .collect();
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data,
        }
    }
}

/// A match of one left pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    /// Sub-pixel disparity, x_left - x_right.
    pub disparity: f64,
    /// Peak score, -1..1.
    pub score: f32,
    /// Curvature of the score around the peak (per px^2); high means a sharp, well-located peak.
    pub curvature: f32,
}

/// Window geometry and acceptance thresholds.
#[derive(Clone, Copy, Debug)]
pub struct MatchParams {
    /// Window half-size: the window is (2h+1)^2.
    pub half: usize,
    /// Peaks below this score are rejected.
    pub min_score: f32,
    /// Windows with less grey-level spread than this (std, 8-bit units) have no texture to match.
    pub min_texture: f32,
    /// A second peak (more than 2 px from the best) within this much of the best score makes the
    /// match ambiguous (repeated or weak texture along the row): rejected.
    pub uniqueness: f32,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self {
            half: 3,
            min_score: 0.85,
            min_texture: 2.0,
            uniqueness: 0.03,
        }
    }
}

/// Finds the disparity of left pixel (x, y) in `[d_min, d_max]`; `None` if the window leaves an image,
/// the window has no texture, the peak is weak or at the end of the range (not a true maximum).
pub fn match_pixel(
    left: &Gray,
    right: &Gray,
    x: usize,
    y: usize,
    d_min: i64,
    d_max: i64,
    p: &MatchParams,
) -> Option<Match> {
    let h = p.half;
    if y < h || y + h >= left.height || x < h || x + h >= left.width {
        return None;
    }
    let side = 2 * h + 1;
    let n = (side * side) as f32;
    // Right windows whose x stays inside the image.
    let d_lo = d_min.max(x as i64 + h as i64 + 1 - left.width as i64);
    let d_hi = d_max.min(x as i64 - h as i64);
    if d_hi - d_lo < 2 {
        return None;
    }
    let nd = (d_hi - d_lo + 1) as usize;
    // Slot j holds the right window at x0 + j; the slots are padded to whole AVX2 vectors where
    // the row has the pixels, so that no slot goes the scalar way.
    let x0 = (x as i64 - d_hi) as usize;
    let padded = nd.next_multiple_of(8);
    let slots = if x0 + padded - 1 + h < right.width {
        padded
    } else {
        nd
    };
    SCRATCH.with_borrow_mut(|scratch| {
        scratch.clear();
        scratch.resize(side * side + 3 * slots, 0.0);
        let (lw, sums) = scratch.split_at_mut(side * side);
        for (k, yy) in (y - h..=y + h).enumerate() {
            lw[k * side..(k + 1) * side]
                .copy_from_slice(&left.data[yy * left.width + x - h..=yy * left.width + x + h]);
        }
        let lmean = lw.iter().sum::<f32>() / n;
        lw.iter_mut().for_each(|v| *v -= lmean);
        let lvar = lw.iter().map(|v| v * v).sum::<f32>();
        if (lvar / n).sqrt() < p.min_texture {
            return None;
        }
        // The right windows' sums, their squares' and their products with the left window.
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { window_sums_avx2(lw, right, (x0, y), h, sums) };
        } else {
            window_sums(lw, right, (x0, y), h, sums);
        }
        #[cfg(not(target_arch = "x86_64"))]
        window_sums(lw, right, (x0, y), h, sums);
        let (s, rest) = sums.split_at_mut(slots);
        let (s2, sl) = rest.split_at_mut(slots);
        // Scores by disparity, d_lo + i at slot nd - 1 - i, written over the sums.
        for j in 0..nd {
            let rvar = s2[j] - s[j] * s[j] / n;
            sl[j] = if rvar > 1e-6 {
                sl[j] / (lvar * rvar).sqrt()
            } else {
                -1.0
            };
        }
        sl[..nd].reverse();
        peak(&sl[..nd], d_lo, p)
    })
}

thread_local! {
    /// [`match_pixel`]'s working memory (the left window, the sums), kept between calls: it runs
    /// some thousand times a target.
    static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The match at the best of `scores` (disparities from `d_lo`), if it is a strong, unique, inner
/// maximum, refined by a parabola.
fn peak(scores: &[f32], d_lo: i64, p: &MatchParams) -> Option<Match> {
    let (i, &best) = scores
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    if best < p.min_score || i == 0 || i + 1 == scores.len() {
        return None;
    }
    let rival = scores
        .iter()
        .enumerate()
        .filter(|(k, _)| k.abs_diff(i) > 2)
        .map(|(_, v)| *v)
        .fold(-1.0f32, f32::max);
    if rival > best - p.uniqueness {
        return None;
    }
    let (a, c) = (scores[i - 1], scores[i + 1]);
    let denom = a - 2.0 * best + c;
    let offset = if denom < 0.0 {
        (0.5 * (a - c) / denom).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    Some(Match {
        disparity: (d_lo + i as i64) as f64 + offset as f64,
        score: best,
        curvature: -denom,
    })
}

/// For each right window centred on row `y` at `x0 + j` (j over the slots of `sums`, a third each):
/// the sum of its pixels, of their squares and of their products with `lw` (the left window less
/// its mean, row-major). Each slot sums its window in row-major order, one window pixel after
/// another, so the sums are the same whatever the vector width; the loop over slots is the one that
/// vectorises, the right pixels of neighbouring slots lying side by side in the row.
#[inline(always)]
fn window_sums(lw: &[f32], right: &Gray, (x0, y): (usize, usize), h: usize, sums: &mut [f32]) {
    let nd = sums.len() / 3;
    let (s, rest) = sums.split_at_mut(nd);
    let (s2, sl) = rest.split_at_mut(nd);
    let side = 2 * h + 1;
    for (ky, yy) in (y - h..=y + h).enumerate() {
        for kx in 0..side {
            let l = lw[ky * side + kx];
            let start = yy * right.width + x0 + kx - h;
            let row = &right.data[start..start + nd];
            for j in 0..nd {
                let r = row[j];
                s[j] += r;
                s2[j] += r * r;
                sl[j] += r * l;
            }
        }
    }
}

/// [`window_sums`] compiled for AVX2: eight slots at a time, the same sums.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn window_sums_avx2(
    lw: &[f32],
    right: &Gray,
    at: (usize, usize),
    h: usize,
    sums: &mut [f32],
) {
    window_sums(lw, right, at, h, sums)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture and the same texture shifted by a fractional disparity.
    fn pair(shift: f64) -> (Gray, Gray) {
        let (w, h) = (120, 40);
        let tex = |x: f64, y: f64| {
            128.0
                + 40.0 * (x * 0.61).sin() * (y * 0.37).cos()
                + 30.0 * (x * 0.23 + y * 0.71).sin()
                + 20.0 * (x * 1.1 - y * 0.3).cos()
        };
        let mk = |s: f64| Gray {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| tex((i % w) as f64 + s, (i / w) as f64) as f32)
                .collect(),
        };
        (mk(0.0), mk(shift))
    }

    #[test]
    fn recovers_a_fractional_disparity() {
        let (l, r) = pair(17.3);
        let m = match_pixel(&l, &r, 60, 20, 0, 40, &MatchParams::default()).unwrap();
        assert!((m.disparity - 17.3).abs() < 0.1, "{m:?}");
        assert!(m.score > 0.95);
    }

    #[test]
    fn rejects_a_periodic_texture_as_ambiguous() {
        let (w, h) = (120, 30);
        let stripes = Gray {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| 128.0 + 60.0 * ((i % w) as f32 * std::f32::consts::TAU / 8.0).sin())
                .collect(),
        };
        assert!(match_pixel(&stripes, &stripes, 60, 15, 0, 40, &MatchParams::default()).is_none());
    }

    #[test]
    fn rejects_flat_windows_and_peaks_at_the_range_end() {
        let flat = Gray {
            width: 50,
            height: 20,
            data: vec![100.0; 1000],
        };
        assert!(match_pixel(&flat, &flat, 25, 10, 0, 10, &MatchParams::default()).is_none());
        let (l, r) = pair(30.0);
        assert!(match_pixel(&l, &r, 60, 20, 0, 20, &MatchParams::default()).is_none());
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_sums_are_the_scalar_sums_bit_for_bit() {
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        let (l, r) = pair(11.7);
        let lw: Vec<f32> = (0..49).map(|k| l.data[k * 7 % 300] - 120.0).collect();
        for nd in [1, 7, 8, 9, 31, 60] {
            let (mut a, mut b) = (vec![0.0f32; 3 * nd], vec![0.0f32; 3 * nd]);
            window_sums(&lw, &r, (5, 20), 3, &mut a);
            // SAFETY: AVX2 checked above.
            unsafe { window_sums_avx2(&lw, &r, (5, 20), 3, &mut b) };
            assert!(
                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{nd}"
            );
        }
    }
}
