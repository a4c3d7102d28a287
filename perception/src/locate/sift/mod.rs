//! `sift-homography`: the sugarcane paper's (000, Sec. 3.3) feature-based location of a box centre.
//!
//! SIFT keypoints and descriptors (Lowe 2004: [`scale_space`], [`keypoints`], [`descriptor`]) are taken
//! in the left box and in the right image's band of the same rows; they are matched under Lowe's
//! ratio test and the rectified pair's epipolar same-row constraint ([`matching`]); a homography is
//! fitted to the matches in a seeded RANSAC ([`ransac`], Eq. 4-5); the left box centre mapped through
//! it gives its right-image point, the disparity d = x_l - x_r and, by triangulation (Eq. 3), the
//! front surface of the target on the centre's ray, which one radius further is its centre (as for
//! the other box-centre methods, [`super::surface_to_centre`]).
//!
//! SIFT is written here: no maintained pure-Rust crate implements it (`imageproc` has none; the
//! registry's search was not reachable from this workplace to look further), and only the patch of a
//! box and its band need it. The paper spends 1537 ms a frame on the whole image on a Jetson Nano; ours
//! works on the box (plus the descriptor's support) and, where a right box pairs with it
//! ([`super::pair_boxes`]), on that box widened by 15 % on each side, otherwise on the band the
//! depth range allows. Detections run in parallel.
//!
//! Left open by the paper and chosen by measurement on the virtual row (`harvester bench localize`):
//! the ratio (Lowe's 0.8), the row tolerance (2 px: rectified rows agree to a fraction of a pixel, a
//! keypoint's position to about one), the RANSAC inlier threshold (1 px), the floor of the disparity
//! uncertainty (0.5 px: what the plane of a homography misses on a curved fruit), and the scale
//! space: the smooth fruit skins of the renders give a box 8-20 keypoints at Lowe's settings, too
//! few for a homography (nearly every target failed), so the first octave is doubled (Lowe Sec. 3.3)
//! and the contrast threshold halved (0.02), and octaves stop below 48 px, since both images of a
//! rectified pair see a target at one scale (half the time, the same errors).
//! The covariance comes from the inlier residuals: the residual variance times the inverse normal
//! matrix of H's parameters, carried to the mapped centre's x ([`ransac::HomographyFit::map_sigma_x`]).

mod descriptor;
mod keypoints;
mod matching;
mod ransac;
mod scale_space;

use super::{BoxPx, Detection, Detections, Localizer, LocateError, box_centre_target, pair_boxes};
use crate::localize::RectifiedPair;
use crate::target::{QualityFlag, Target3d};
use image::RgbImage;
use keypoints::DetectParams;
use matching::{Feature, MatchParams};
use ransac::RansacParams;
use rayon::prelude::*;
use scale_space::{Plane, ScaleParams, ScaleSpace};

/// Parameters of the method.
#[derive(Clone, Debug)]
pub struct SiftHomography {
    pub min_depth: f64,
    pub max_depth: f64,
    pub scale: ScaleParams,
    pub detect: DetectParams,
    /// Lowe's distance ratio.
    pub ratio: f32,
    /// Epipolar tolerance: largest row difference of a match, pixels.
    pub max_dy: f64,
    pub ransac_threshold_px: f64,
    pub min_inliers: usize,
    /// Share of a paired right box's width the band reaches beyond it on each side.
    pub band_slack: f64,
    /// Pixels around a region that its keypoints' descriptors may read.
    pub margin_px: u32,
    /// Disparity uncertainty added to H's own, pixels (measured on the virtual row).
    pub sigma_model_px: f64,
    pub seed: u64,
}

impl Default for SiftHomography {
    fn default() -> Self {
        Self {
            min_depth: 0.2,
            max_depth: 1.5,
            scale: ScaleParams {
                double_first: true,
                min_side: 48,
                ..ScaleParams::default()
            },
            detect: DetectParams {
                contrast: 0.02,
                ..DetectParams::default()
            },
            ratio: 0.8,
            max_dy: 2.0,
            ransac_threshold_px: 1.0,
            min_inliers: 6,
            band_slack: 0.15,
            margin_px: 12,
            sigma_model_px: 0.5,
            seed: 0x5eed_0000,
        }
    }
}

/// Keypoints and descriptors of the rectangle `keep` (x0 y0 x1 y1, image pixels) of `img`, read with
/// `margin` pixels around it.
fn features(
    img: &RgbImage,
    keep: [f64; 4],
    margin: u32,
    scale: ScaleParams,
    detect: &DetectParams,
) -> Vec<Feature> {
    let (w, h) = (img.width(), img.height());
    let clamp = |v: f64, hi: u32| v.clamp(0.0, hi as f64) as u32;
    let x0 = clamp(keep[0].floor() - margin as f64, w);
    let y0 = clamp(keep[1].floor() - margin as f64, h);
    let x1 = clamp(keep[2].ceil() + margin as f64, w);
    let y1 = clamp(keep[3].ceil() + margin as f64, h);
    if x1 <= x0 + 8 || y1 <= y0 + 8 {
        return Vec::new();
    }
    let patch = Plane::cut(img, x0, y0, x1, y1);
    let ss = ScaleSpace::build(&patch, scale);
    let (ox, oy) = (x0 as f64, y0 as f64);
    let local = [keep[0] - ox, keep[1] - oy, keep[2] - ox, keep[3] - oy];
    keypoints::detect(&ss, detect, local)
        .iter()
        .map(|k| Feature {
            x: k.x + ox,
            y: k.y + oy,
            descriptor: descriptor::describe(&ss, k),
        })
        .collect()
}

impl SiftHomography {
    fn locate_one(
        &self,
        pair: &RectifiedPair<'_>,
        det: &Detection,
        right_box: Option<BoxPx>,
        index: usize,
    ) -> Result<Target3d, LocateError> {
        let rect = pair.rectification;
        let (w, h) = (pair.left.width() as f64, pair.left.height() as f64);
        let b = det.bbox;
        if b.width() < 4.0 || b.height() < 4.0 || b.x1 < 0.0 || b.y1 < 0.0 || b.x2 > w || b.y2 > h {
            return Err(LocateError::BadBox);
        }
        let d_min = rect.f * rect.baseline / self.max_depth;
        let d_max = rect.f * rect.baseline / self.min_depth;
        let (bx0, bx1) = match right_box {
            Some(r) => (
                r.x1 - self.band_slack * r.width(),
                r.x2 + self.band_slack * r.width(),
            ),
            None => (b.x1 - d_max, b.x2 - d_min),
        };
        let band = [
            bx0.max(0.0),
            (b.y1 - self.max_dy).max(0.0),
            bx1.min(w),
            (b.y2 + self.max_dy).min(h),
        ];
        if band[2] <= band[0] + 4.0 {
            return Err(LocateError::BadBox);
        }
        let left = features(
            pair.left,
            [b.x1, b.y1, b.x2, b.y2],
            self.margin_px,
            self.scale,
            &self.detect,
        );
        let right = features(pair.right, band, self.margin_px, self.scale, &self.detect);
        let matches = matching::match_features(
            &left,
            &right,
            &MatchParams {
                ratio: self.ratio,
                max_dy: self.max_dy,
                d_min,
                d_max,
            },
        );
        let fit = ransac::fit_homography(
            &matches,
            &RansacParams {
                threshold: self.ransac_threshold_px,
                max_iterations: 500,
                confidence: 0.999,
                seed: self.seed ^ (index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
            },
            self.min_inliers,
        )
        .ok_or_else(|| {
            LocateError::NoMatch(format!(
                "{} matches of {} left and {} right keypoints hold no homography of {} inliers",
                matches.len(),
                left.len(),
                right.len(),
                self.min_inliers
            ))
        })?;
        let (bcx, bcy) = b.centre();
        let (xr, _) = fit.map((bcx, bcy));
        let d = bcx - xr;
        if !(d_min..=d_max).contains(&d) {
            return Err(LocateError::NoMatch(format!(
                "disparity {d:.1} px outside the depth range"
            )));
        }
        let mut flags = Vec::new();
        if fit.inliers.len() < 2 * self.min_inliers {
            flags.push(QualityFlag::FewPoints);
        }
        if 2 * fit.inliers.len() < matches.len() {
            flags.push(QualityFlag::ManyOutliers);
        }
        let sigma_h = fit.map_sigma_x((bcx, bcy));
        let sigma_d = (sigma_h * sigma_h + self.sigma_model_px * self.sigma_model_px).sqrt();
        Ok(Target3d {
            confidence: fit.inliers.len() as f64 / matches.len() as f64,
            flags,
            points: fit.inliers.len(),
            ..box_centre_target(rect, &b, det.class, d, sigma_d, "sift-homography")
        })
    }
}

impl Localizer for SiftHomography {
    fn name(&self) -> &'static str {
        "sift-homography"
    }

    fn locate(
        &self,
        pair: &RectifiedPair<'_>,
        dets: &Detections<'_>,
    ) -> Vec<Result<Target3d, LocateError>> {
        let rect = pair.rectification;
        let d_min = rect.f * rect.baseline / self.max_depth;
        let d_max = rect.f * rect.baseline / self.min_depth;
        let paired = dets
            .right
            .map(|right| pair_boxes(dets.left, right, d_min, d_max));
        dets.left
            .par_iter()
            .enumerate()
            .map(|(i, det)| {
                let right_box = match (&paired, dets.right) {
                    (Some(p), Some(right)) => p[i].map(|j| right[j].bbox),
                    _ => None,
                };
                self.locate_one(pair, det, right_box, i)
            })
            .collect()
    }
}
