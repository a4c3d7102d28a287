//! `lbp-ncc`: the Camellia paper's (004, Sec. 2.2) LBP texture matching of the box centre.
//!
//! Left and right boxes of one fruit are paired by the epipolar band (+-5 px) and order consistency
//! ([`super::pair_boxes`]). The basic 3x3 local binary pattern of the grey image, invariant to the
//! gain and offset between the cameras, is matched by the normalised correlation coefficient (OpenCV's
//! `TM_CCOEFF_NORMED`): the template is the LBP map of the left box's centre region a quarter of the
//! box's width and height; it slides over the LBP map of the right box's centre region half the right
//! box's size; the best placement's centre is the right image's point of the left box centre. The paper
//! takes the integer peak at 3072x2048; at the harvester's 1280x720 a parabola through the scores
//! around the peak (in x, the disparity axis) adds the sub-pixel step the lower resolution needs
//! (measured on the virtual row: mean error down by a third).

use super::{BoxPx, Detections, Localizer, LocateError, box_centre_target, pair_boxes};
use crate::localize::RectifiedPair;
use crate::target::{QualityFlag, Target3d};
use crate::zncc::Gray;

/// Parameters of the LBP matcher.
#[derive(Clone, Debug)]
pub struct LbpNcc {
    pub min_depth: f64,
    pub max_depth: f64,
    /// Peaks below this correlation are no match.
    pub min_score: f64,
    /// Disparity uncertainty of a refined peak, pixels (measured on the virtual row).
    pub sigma_disparity_px: f64,
}

impl Default for LbpNcc {
    fn default() -> Self {
        Self {
            min_depth: 0.2,
            max_depth: 1.5,
            min_score: 0.3,
            sigma_disparity_px: 0.3,
        }
    }
}

/// A rectangle of an image, integer pixels, inclusive start, exclusive end.
#[derive(Clone, Copy, Debug)]
struct Rect {
    x0: i64,
    y0: i64,
    w: usize,
    h: usize,
}

impl Rect {
    /// The rectangle `frac` of the box's size around its centre (at least 3x3).
    fn centred(b: &BoxPx, frac: f64) -> Rect {
        let (cx, cy) = b.centre();
        let w = ((b.width() * frac).round() as usize).max(3);
        let h = ((b.height() * frac).round() as usize).max(3);
        Rect {
            x0: (cx - w as f64 / 2.0).round() as i64,
            y0: (cy - h as f64 / 2.0).round() as i64,
            w,
            h,
        }
    }

    fn inside(&self, img: &Gray) -> bool {
        self.x0 >= 1
            && self.y0 >= 1
            && self.x0 as usize + self.w < img.width
            && self.y0 as usize + self.h < img.height
    }
}

/// The basic LBP code of (x, y): bit k set when neighbour k (clockwise from top-left) is at least
/// as bright as the centre. The caller keeps (x, y) one pixel inside the image.
fn lbp(img: &Gray, x: usize, y: usize) -> f32 {
    const N: [(i64, i64); 8] = [
        (-1, -1),
        (0, -1),
        (1, -1),
        (1, 0),
        (1, 1),
        (0, 1),
        (-1, 1),
        (-1, 0),
    ];
    let c = img.data[y * img.width + x];
    let mut code = 0u32;
    for (k, (dx, dy)) in N.iter().enumerate() {
        let v = img.data[(y as i64 + dy) as usize * img.width + (x as i64 + dx) as usize];
        code |= u32::from(v >= c) << k;
    }
    code as f32
}

/// The LBP map of a rectangle, row-major.
fn lbp_map(img: &Gray, r: Rect) -> Vec<f32> {
    let mut out = Vec::with_capacity(r.w * r.h);
    for y in 0..r.h {
        for x in 0..r.w {
            out.push(lbp(img, r.x0 as usize + x, r.y0 as usize + y));
        }
    }
    out
}

/// Normalised correlation coefficient of a template over every placement in a search map
/// (`TM_CCOEFF_NORMED`); scores row-major over (sw - tw + 1) x (sh - th + 1) placements.
fn ccoeff_normed(t: &[f32], tw: usize, th: usize, s: &[f32], sw: usize, sh: usize) -> Vec<f64> {
    let n = (tw * th) as f64;
    let tm = t.iter().map(|&v| v as f64).sum::<f64>() / n;
    let tc: Vec<f64> = t.iter().map(|&v| v as f64 - tm).collect();
    let tn = tc.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (pw, ph) = (sw + 1 - tw, sh + 1 - th);
    let mut out = vec![0.0; pw * ph];
    for py in 0..ph {
        for px in 0..pw {
            let (mut sum, mut sum2, mut cross) = (0.0, 0.0, 0.0);
            for y in 0..th {
                let row = &s[(py + y) * sw + px..(py + y) * sw + px + tw];
                for (x, &v) in row.iter().enumerate() {
                    let v = v as f64;
                    sum += v;
                    sum2 += v * v;
                    cross += tc[y * tw + x] * v;
                }
            }
            let var = sum2 - sum * sum / n;
            out[py * pw + px] = if var > 1e-9 && tn > 1e-9 {
                cross / (tn * var.sqrt())
            } else {
                0.0
            };
        }
    }
    out
}

/// Parabola vertex offset through three samples around a peak, in -0.5..0.5.
fn parabola(a: f64, b: f64, c: f64) -> f64 {
    let den = a - 2.0 * b + c;
    if den < 0.0 {
        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// A right box for a left box when the detector ran on the left image only: the left box shifted by
/// the disparity at which its centre region (half its size, grey) correlates best along its rows.
pub fn transfer_box(l: &Gray, r: &Gray, b: &BoxPx, d_min: f64, d_max: f64) -> Option<BoxPx> {
    let t = Rect::centred(b, 0.5);
    if !t.inside(l) {
        return None;
    }
    let templ: Vec<f32> = (0..t.h)
        .flat_map(|y| (0..t.w).map(move |x| (x, y)))
        .map(|(x, y)| l.data[(t.y0 as usize + y) * l.width + t.x0 as usize + x])
        .collect();
    let d_lo = d_min.floor().max(0.0) as i64;
    let d_hi = (d_max.ceil() as i64).min(t.x0 - 1);
    if d_hi <= d_lo {
        return None;
    }
    let s = Rect {
        x0: t.x0 - d_hi,
        y0: t.y0,
        w: t.w + (d_hi - d_lo) as usize,
        h: t.h,
    };
    let search: Vec<f32> = (0..s.h)
        .flat_map(|y| (0..s.w).map(move |x| (x, y)))
        .map(|(x, y)| r.data[(s.y0 as usize + y) * r.width + s.x0 as usize + x])
        .collect();
    let scores = ccoeff_normed(&templ, t.w, t.h, &search, s.w, s.h);
    let (best, _) = scores
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let d = (d_hi - best as i64) as f64;
    Some(b.shifted(d))
}

/// The right box of every left detection: its paired right detection when the detector ran on both
/// images, else the left box transferred by correlation (`true`: inferred). Shared by the box-centre
/// matchers (`census`, `lbp-ncc`).
pub fn right_boxes(
    l: &Gray,
    r: &Gray,
    dets: &Detections<'_>,
    d_min: f64,
    d_max: f64,
) -> Vec<Result<(BoxPx, bool), LocateError>> {
    let paired = dets
        .right
        .map(|right| (right, pair_boxes(dets.left, right, d_min, d_max)));
    dets.left
        .iter()
        .enumerate()
        .map(|(i, det)| match &paired {
            Some((right, p)) => Ok((right[p[i].ok_or(LocateError::NoRightBox)?].bbox, false)),
            None => transfer_box(l, r, &det.bbox, d_min, d_max)
                .map(|b| (b, true))
                .ok_or(LocateError::NoRightBox),
        })
        .collect()
}

impl Localizer for LbpNcc {
    fn name(&self) -> &'static str {
        "lbp-ncc"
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
            .zip(right_boxes(&l, &r, dets, d_min, d_max))
            .map(|(det, right)| {
                let (right_box, inferred) = right?;
                let mut flags = Vec::new();
                if inferred {
                    flags.push(QualityFlag::RightBoxInferred);
                }
                let t = Rect::centred(&det.bbox, 0.25);
                let mut s = Rect::centred(&right_box, 0.5);
                // The region to match must hold the template at least once.
                s.w = s.w.max(t.w + 2);
                s.h = s.h.max(t.h + 2);
                if !t.inside(&l) || !s.inside(&r) {
                    return Err(LocateError::BadBox);
                }
                let templ = lbp_map(&l, t);
                let search = lbp_map(&r, s);
                let scores = ccoeff_normed(&templ, t.w, t.h, &search, s.w, s.h);
                let pw = s.w + 1 - t.w;
                let (best, &score) = scores
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .ok_or(LocateError::BadBox)?;
                if score < self.min_score {
                    return Err(LocateError::NoMatch(format!(
                        "best LBP correlation {score:.2} below {:.2}",
                        self.min_score
                    )));
                }
                let (px, py) = (best % pw, best / pw);
                let sub = if px > 0 && px + 1 < pw {
                    let row = py * pw;
                    parabola(scores[row + px - 1], score, scores[row + px + 1])
                } else {
                    flags.push(QualityFlag::AmbiguousMatch);
                    0.0
                };
                // Template centre in the left image and its placement's centre in the right.
                let lx = t.x0 as f64 + (t.w as f64 - 1.0) / 2.0;
                let rx = s.x0 as f64 + px as f64 + sub + (t.w as f64 - 1.0) / 2.0;
                let d = lx - rx;
                if d < d_min || d > d_max {
                    return Err(LocateError::NoMatch(format!(
                        "disparity {d:.1} px outside the depth range"
                    )));
                }
                Ok(Target3d {
                    confidence: score.clamp(0.0, 1.0),
                    flags,
                    points: t.w * t.h,
                    ..box_centre_target(
                        rect,
                        &det.bbox,
                        det.class,
                        d,
                        self.sigma_disparity_px,
                        "lbp-ncc",
                    )
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ccoeff_normed_finds_the_template_where_it_was_cut() {
        let (sw, sh) = (20, 12);
        let s: Vec<f32> = (0..sw * sh)
            .map(|i| ((i * i * 7919 + i * 31 + 7) % 251) as f32)
            .collect();
        let (tw, th, ox, oy) = (5, 4, 9, 3);
        let t: Vec<f32> = (0..th)
            .flat_map(|y| (0..tw).map(move |x| (x, y)))
            .map(|(x, y)| s[(oy + y) * sw + ox + x])
            .collect();
        let scores = ccoeff_normed(&t, tw, th, &s, sw, sh);
        let pw = sw + 1 - tw;
        let best = scores
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!((best % pw, best / pw), (ox, oy));
        assert!((scores[best] - 1.0).abs() < 1e-9);
    }
}
