//! `census`: the tomato paper's (001, Sec. 2.4) improved census matching of the box centre.
//!
//! - The census code of a pixel compares every neighbour of its window with the window's mean grey
//!   value, not with the centre pixel, so noise on one pixel does not flip the whole code (Eq. 4).
//! - The left box centre is searched only across the width of its right box, on the same row (Eq. 5).
//! - Among the positions of minimum Hamming distance, the one nearest the right box's centre wins
//!   (Eq. 6): the paper's answer to the many ties of a single-pixel census cost.
//! - When the box centre lies on a leaf or branch (by colour), Otsu segmentation of the box moves the
//!   match point to the centroid of the largest fruit region (Sec. 2.4.3, [`super::otsu`]).
//!
//! Left open by the paper and chosen by measurement on the virtual row (`harvester bench localize`):
//! the census window (9x9: 7x7 gave more ties, 11x11 smeared the fruit edge), and a small aggregation
//! of the Hamming cost over the neighbours of the point (5x5), which with a parabola through the
//! costs around the minimum gives the sub-pixel disparity a single pixel's integer cost cannot; with
//! `aggregate_half = 0` the method is the paper's single-pixel matcher. Where no right box exists
//! (boxes only from the left image), the right box is the left one shifted by a coarse disparity of
//! its centre region ([`super::lbp_ncc::transfer_box`]).

use super::otsu::segment_box;
use super::{Detections, Localizer, LocateError, box_centre_target};
use crate::localize::RectifiedPair;
use crate::target::{QualityFlag, Target3d};
use crate::zncc::Gray;

/// Parameters of the census matcher.
#[derive(Clone, Debug)]
pub struct CensusMatch {
    /// Census window half-size: (2h+1)^2 - 1 bits, at most 120.
    pub window_half: usize,
    /// Half-size of the square over which Hamming costs are summed; 0 is the paper's single pixel.
    pub aggregate_half: usize,
    /// Depth range, metres.
    pub min_depth: f64,
    pub max_depth: f64,
    /// Disparity uncertainty of a unique, refined minimum, pixels (measured on the virtual row).
    pub sigma_disparity_px: f64,
}

impl Default for CensusMatch {
    fn default() -> Self {
        Self {
            window_half: 4,
            aggregate_half: 2,
            min_depth: 0.2,
            max_depth: 1.5,
            sigma_disparity_px: 0.25,
        }
    }
}

/// The census code of (x, y): bit k set when neighbour k is darker than the window's mean.
fn census_code(img: &Gray, x: usize, y: usize, h: usize) -> Option<u128> {
    if x < h || y < h || x + h >= img.width || y + h >= img.height {
        return None;
    }
    let mut sum = 0.0f32;
    for yy in y - h..=y + h {
        for xx in x - h..=x + h {
            if (xx, yy) != (x, y) {
                sum += img.data[yy * img.width + xx];
            }
        }
    }
    let n = ((2 * h + 1) * (2 * h + 1) - 1) as f32;
    let mean = sum / n;
    let mut code = 0u128;
    for yy in y - h..=y + h {
        for xx in x - h..=x + h {
            if (xx, yy) != (x, y) {
                code = (code << 1) | u128::from(img.data[yy * img.width + xx] < mean);
            }
        }
    }
    Some(code)
}

impl CensusMatch {
    /// The right-image x of left pixel (x, y), searched over `[xr_lo, xr_hi]`; ties go to the one
    /// nearest `xr_centre`. Returns the sub-pixel right x and whether the minimum was tied.
    ///
    /// The codes of the left window and of the right rows the search touches are computed once, then
    /// each candidate's cost is a sum of XOR popcounts over the aggregation square.
    #[allow(clippy::too_many_arguments)]
    fn search(
        &self,
        l: &Gray,
        r: &Gray,
        x: usize,
        y: usize,
        xr_lo: usize,
        xr_hi: usize,
        xr_centre: f64,
    ) -> Option<(f64, bool)> {
        let (a, h) = (self.aggregate_half, self.window_half);
        if y < a || x < a || xr_lo < a {
            return None;
        }
        let side = 2 * a + 1;
        let mut left = Vec::with_capacity(side * side);
        for yy in y - a..=y + a {
            for xx in x - a..=x + a {
                left.push(census_code(l, xx, yy, h)?);
            }
        }
        let (rx0, rx1) = (xr_lo - a, xr_hi + a);
        let row_len = rx1 - rx0 + 1;
        let right: Vec<Option<u128>> = (y - a..=y + a)
            .flat_map(|yy| (rx0..=rx1).map(move |xx| (xx, yy)))
            .map(|(xx, yy)| census_code(r, xx, yy, h))
            .collect();
        let costs: Vec<(usize, u32)> = (xr_lo..=xr_hi)
            .filter_map(|xr| {
                let mut total = 0;
                for dy in 0..side {
                    for dx in 0..side {
                        let code = right[dy * row_len + (xr - a - rx0) + dx]?;
                        total += (left[dy * side + dx] ^ code).count_ones();
                    }
                }
                Some((xr, total))
            })
            .collect();
        let min = costs.iter().map(|c| c.1).min()?;
        let ties: Vec<usize> = costs.iter().filter(|c| c.1 == min).map(|c| c.0).collect();
        let best = *ties.iter().min_by(|a, b| {
            (**a as f64 - xr_centre)
                .abs()
                .total_cmp(&(**b as f64 - xr_centre).abs())
        })?;
        // Sub-pixel: a parabola through the costs at best-1, best, best+1, where both exist.
        let at = |xr: usize| costs.iter().find(|c| c.0 == xr).map(|c| c.1 as f64);
        let sub = match (best.checked_sub(1).and_then(at), at(best + 1)) {
            (Some(cm), Some(cp)) => {
                let c0 = min as f64;
                let den = cm - 2.0 * c0 + cp;
                if den > 0.0 {
                    (0.5 * (cm - cp) / den).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        let contiguous = ties.iter().all(|t| t.abs_diff(best) <= 1);
        Some((best as f64 + sub, !contiguous))
    }
}

impl Localizer for CensusMatch {
    fn name(&self) -> &'static str {
        "census"
    }

    fn locate(
        &self,
        pair: &RectifiedPair<'_>,
        dets: &Detections<'_>,
    ) -> Vec<Result<Target3d, LocateError>> {
        let rect = pair.rectification;
        let (l, r) = (Gray::from_rgb(pair.left), Gray::from_rgb(pair.right));
        let d_min = rect.f * rect.baseline / self.max_depth;
        let d_max = rect.f * rect.baseline / self.min_depth;
        dets.left
            .iter()
            .zip(super::lbp_ncc::right_boxes(&l, &r, dets, d_min, d_max))
            .map(|(det, right)| {
                let (right_box, inferred) = right?;
                let mut flags = Vec::new();
                if inferred {
                    flags.push(QualityFlag::RightBoxInferred);
                }
                let (bcx, bcy) = det.bbox.centre();
                // Match point: the box centre, or the largest fruit region's centroid when the centre
                // is covered.
                let (mx, my) = match segment_box(pair.left, &det.bbox, det.class) {
                    Some(s) if !s.centre_on_target => match s.largest_centroid {
                        Some(c) => {
                            flags.push(QualityFlag::OccludedCentreMoved);
                            c
                        }
                        None => (bcx, bcy),
                    },
                    _ => (bcx, bcy),
                };
                let (x, y) = (mx.round() as usize, my.round() as usize);
                let (rcx, _) = right_box.centre();
                // The search range is the right box's width, shifted with the match point.
                let shift = mx - bcx;
                let half_w = 0.5 * right_box.width();
                let lo = (rcx + shift - half_w).max(0.0).floor() as usize;
                let hi = ((rcx + shift + half_w).ceil() as usize).min(x);
                if hi <= lo {
                    return Err(LocateError::BadBox);
                }
                let (xr, tied) = self
                    .search(&l, &r, x, y, lo, hi, rcx + shift)
                    .ok_or(LocateError::BadBox)?;
                if tied {
                    flags.push(QualityFlag::AmbiguousMatch);
                }
                let d = x as f64 - xr;
                // The boxes' own disparity bounds the answer: a fruit's surface is a few pixels of
                // disparity from its outline's, so a minimum a quarter of the box away is the
                // background or a leaf behind (measured: every such match on the virtual row was
                // more than 20 mm off).
                let d_boxes = bcx - rcx;
                if (d - d_boxes).abs() > 0.25 * det.bbox.width().max(8.0) {
                    return Err(LocateError::NoMatch(format!(
                        "census minimum at disparity {d:.1} px, the boxes' is {d_boxes:.1} px"
                    )));
                }
                if d < d_min || d > d_max {
                    return Err(LocateError::NoMatch(format!(
                        "disparity {d:.1} px outside the depth range"
                    )));
                }
                let sigma_d = if tied {
                    4.0 * self.sigma_disparity_px
                } else {
                    self.sigma_disparity_px
                };
                // X and Y from the box centre's ray at the measured depth: the box centre is the
                // fruit's, the moved point only carries the depth.
                Ok(Target3d {
                    confidence: if tied { 0.5 } else { 1.0 },
                    flags,
                    ..box_centre_target(rect, &det.bbox, det.class, d, sigma_d, "census")
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_code_compares_with_the_window_mean_not_the_centre() {
        // A bright centre pixel on a flat window: the classic census sets every bit, ours none.
        let mut g = Gray {
            width: 9,
            height: 9,
            data: vec![50.0; 81],
        };
        g.data[4 * 9 + 4] = 250.0;
        assert_eq!(census_code(&g, 4, 4, 4), Some(0));
        g.data[0] = 10.0;
        assert_eq!(census_code(&g, 4, 4, 4).map(u128::count_ones), Some(1));
    }
}
