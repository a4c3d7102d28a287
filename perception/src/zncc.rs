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

    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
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
    let n = ((2 * h + 1) * (2 * h + 1)) as f32;
    let mut lw = Vec::with_capacity(n as usize);
    for yy in y - h..=y + h {
        for xx in x - h..=x + h {
            lw.push(left.at(xx, yy));
        }
    }
    let lmean = lw.iter().sum::<f32>() / n;
    lw.iter_mut().for_each(|v| *v -= lmean);
    let lvar = lw.iter().map(|v| v * v).sum::<f32>();
    if (lvar / n).sqrt() < p.min_texture {
        return None;
    }
    // Right windows whose x stays inside the image.
    let d_lo = d_min.max(x as i64 + h as i64 + 1 - left.width as i64);
    let d_hi = d_max.min(x as i64 - h as i64);
    if d_hi - d_lo < 2 {
        return None;
    }
    let mut scores = Vec::with_capacity((d_hi - d_lo + 1) as usize);
    for d in d_lo..=d_hi {
        let xr = (x as i64 - d) as usize;
        let (mut s, mut s2, mut sl) = (0.0f32, 0.0f32, 0.0f32);
        let mut k = 0;
        for yy in y - h..=y + h {
            let row = &right.data[yy * right.width + xr - h..=yy * right.width + xr + h];
            for &r in row {
                s += r;
                s2 += r * r;
                sl += r * lw[k];
                k += 1;
            }
        }
        let rvar = s2 - s * s / n;
        let score = if rvar > 1e-6 {
            sl / (lvar * rvar).sqrt()
        } else {
            -1.0
        };
        scores.push(score);
    }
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
}
