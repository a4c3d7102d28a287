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
//! depth range allows. Detections, and the two images of each, run in parallel.
//!
//! Left open by the paper and chosen by measurement on the virtual row (`harvester bench localize`):
//! the ratio (Lowe's 0.8), the row tolerance (2 px: rectified rows agree to a fraction of a pixel, a
//! keypoint's position to about one), the RANSAC inlier threshold (1 px), the floor of the disparity
//! uncertainty (0.5 px: what the plane of a homography misses on a curved fruit), and the scale
//! space: the smooth fruit skins of the renders give a box 8-20 keypoints at Lowe's settings, too
//! few for a homography (nearly every target failed), so the first octave is doubled (Lowe Sec. 3.3)
//! and the contrast threshold halved (0.02), and octaves stop below 48 px, since both images of a
//! rectified pair see a target at one scale (half the time, the same errors).
//!
//! Speed (issue 6: at most 100 ms a pair of 10 targets on 2 cores): a box's keypoints' windows
//! overlap many times over, so each Gaussian image's gradient magnitude and orientation are taken
//! once ([`gradient`], as Lowe Sec. 5 precomputes them), the orientation by a polynomial
//! arctangent within 2e-5 rad of `atan2`; the Gaussian weights of the orientation histogram and the
//! descriptor are separable and tabulated; the descriptor's window is walked row by row over the
//! rotated square only, its bins found first and its votes cast after (OpenCV's layout); the blur
//! takes its symmetric taps in register blocks; the extremum scan tests a row's neighbours eight
//! samples at a time before the 26-neighbour test. None of this changes a parameter. Measured by
//! `harvester bench localize --scenes 10` (seeds 1-10) against the per-sample `atan2`/`exp`
//! version: the same failures and p95 in all four crops, means within 0.05 mm (summation order),
//! and 3 to 4 times less time a target (`--scenes 4`, load 1.7-1.9, the old build run alternately
//! with this one: tomato 34.9-39.0 -> 9.2-10.2 ms, Camellia 19.4-22.8 -> 5.8-9.2, goji 10.3-11.3 ->
//! 3.2-3.3, sugarcane 5.2-5.7 -> 1.7-2.8).
//! x86-64's baseline instruction set is SSE2 (four float lanes, no packed integer minimum), so the
//! descriptor, the blur's taps, the DoG differences and the gradient rows are also compiled for AVX2
//! and for AVX-512 (the `multiversion` crate), the version chosen at run time from the CPU found: one
//! binary runs on any x86-64 and is faster where the wider lanes exist. Rust fuses no product and
//! sum into an FMA of its own accord, so every version gives the same bits (`harvester bench
//! localize` prints the same errors to the digit). The descriptor's row buffers and weight table are
//! reused from keypoint to keypoint. Measured on tomato against the SSE2 build, run alternately in
//! one session (least of 20 repetitions of 2 scenes): 13.2-13.4 -> 10.3-10.7 ms a target on one
//! thread, 6.8-7.1 -> 5.3-5.4 on two (AVX2 alone: 11.1-11.9 on one). Tried and left out: AVX2 for
//! the extremum pre-test and the orientation histogram (no gain), two interleaved descriptor
//! histograms against store-to-load chains (no gain).
//! Left as it is, by measurement: the doubled first octave (without it 42 of 120 tomato and
//! 62 of 120 Camellia targets fail at contrast 0.02, and 8 and 51 at 0.01) and every keypoint
//! described (keeping the 100 or 200 strongest a patch, as OpenCV's `nfeatures`, raises tomato's
//! mean from 10.6 to 16.2 or 13.0 mm).
//!
//! Ours beyond the paper, by measurement: a leaf over a fruit is veined where the fruit skin is
//! smooth, so its keypoints outnumber the fruit's and the homography fits the leaf's plane, 30-40
//! mm in front (every tomato target 20-40 mm off at `--scenes 10` had all its inliers on green
//! pixels). The box's keypoints on target-coloured pixels (the census method's colour index, paper
//! 001, [`colour_index`] >= 0) are fitted first, all of them where fewer than twice `min_inliers`
//! are left or they hold no homography (`foliage_gate`). At `--scenes 10`, without -> with: tomato
//! mean 10.5 -> 5.2 mm, median 3.5 -> 2.8, p95 39.3 -> 9.5, within 2 sigma 66 -> 85 %, failures 1
//! -> 1; Camellia 4.7 -> 3.4, p95 8.1 -> 5.0, 83 -> 89 %, 0 failures; sugarcane unchanged (2.4 mm,
//! p95 4.5 -> 4.4, 98 -> 97 %, 18 failures); goji locates 6 of 109 either way.
//! The covariance comes from the inlier residuals: the residual variance times the inverse normal
//! matrix of H's parameters, carried to the mapped centre's x ([`ransac::HomographyFit::map_sigma_x`]).

mod descriptor;
mod gradient;
mod keypoints;
mod matching;
mod ransac;
mod scale_space;

use super::otsu::colour_index;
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
    /// Pixels around a region that its keypoints' descriptors may read. The margin is cut and
    /// blurred with the box, so it costs time on every octave; samples beyond it are left out of
    /// the descriptor. Measured at `--scenes 10` (seeds 1-10) against 12 px: 8 px gave tomato
    /// 5.21 / 9.52 mm mean / p95 (5.24 / 9.52) at 8.5-9.5 ms a target (10.4-11.7, the same load),
    /// Camellia 3.36 / 4.86 (3.39 / 4.96), sugarcane 2.20 / 3.98 mm with 22 of 108 failures (2.37 /
    /// 4.41, 18); 5 px raised tomato's median from 2.83 to 3.00 mm.
    pub margin_px: u32,
    /// Disparity uncertainty added to H's own, pixels (measured on the virtual row).
    pub sigma_model_px: f64,
    /// Fit the box's keypoints on target-coloured pixels first ([`colour_index`] >= 0).
    pub foliage_gate: bool,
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
            margin_px: 8,
            sigma_model_px: 0.5,
            foliage_gate: true,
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
    let kps = keypoints::detect(&ss, detect, local);
    kps.iter()
        .zip(descriptor::describe_all(&ss, &kps))
        .map(|(k, descriptor)| Feature {
            x: k.x + ox,
            y: k.y + oy,
            descriptor,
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
        // The two images' features in parallel too, so that the last targets of a pair keep both
        // cores busy.
        let (left, right) = rayon::join(
            || {
                features(
                    pair.left,
                    [b.x1, b.y1, b.x2, b.y2],
                    self.margin_px,
                    self.scale,
                    &self.detect,
                )
            },
            || features(pair.right, band, self.margin_px, self.scale, &self.detect),
        );
        let fit_of = |left: &[Feature]| {
            let matches = matching::match_features(
                left,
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
            );
            (matches, fit)
        };
        // The box's keypoints on target-coloured pixels first: a textured leaf over a smooth fruit
        // otherwise gives the dominant plane (see the module doc); all of them where too few are
        // left or those hold no homography.
        let on_target: Vec<Feature> = if self.foliage_gate {
            left.iter()
                .filter(|f| {
                    let p = pair.left.get_pixel(f.x as u32, f.y as u32).0;
                    colour_index(det.class, p) >= 0.0
                })
                .copied()
                .collect()
        } else {
            Vec::new()
        };
        let gated = (on_target.len() >= 2 * self.min_inliers).then(|| fit_of(&on_target));
        let (matches, fit) = match gated {
            Some((m, Some(f))) => (m, Some(f)),
            _ => fit_of(&left),
        };
        let fit = fit.ok_or_else(|| {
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

#[cfg(test)]
mod tests {
    use super::keypoints::tests::texture;
    use super::*;
    use crate::Rectification;
    use drivers::camera::StereoCalibration;
    use drivers::crop::Crop;

    /// A rectified pair of a red textured fruit plane at depth 0.5 m whose box is 60 % covered, on
    /// its left, by a green, more strongly veined leaf plane at 0.45 m.
    fn leaf_over_fruit(rect: &Rectification) -> (RgbImage, RgbImage, BoxPx, f64) {
        let (w, h) = (640u32, 240u32);
        let fb = rect.f * rect.baseline;
        let (d_fruit, d_leaf) = (fb / 0.5, fb / 0.45);
        let bx = BoxPx {
            x1: 380.0,
            y1: 70.0,
            x2: 500.0,
            y2: 170.0,
        };
        let (fruit, leaf) = (
            texture(w as usize, h as usize, 21),
            texture(w as usize, h as usize, 4),
        );
        let leaf_x = |xl: f64| xl >= bx.x1 - 20.0 && xl < bx.x1 + 0.6 * bx.width();
        let fruit_x = |xl: f64| xl >= bx.x1 - 30.0 && xl < bx.x2 + 30.0;
        let shade = |xl: f64, y: u32| -> [u8; 3] {
            let (xi, yi) = (xl.round().clamp(0.0, w as f64 - 1.0) as usize, y as usize);
            if leaf_x(xl) && (60..180).contains(&y) {
                let t = (2.0 * leaf.at(xi, yi) - 0.5).clamp(0.0, 1.0);
                [(20.0 + 40.0 * t) as u8, (60.0 + 190.0 * t) as u8, 40]
            } else if fruit_x(xl) && (50..190).contains(&y) {
                let t = fruit.at(xi, yi);
                [(80.0 + 170.0 * t) as u8, (20.0 + 60.0 * t) as u8, 30]
            } else {
                [90, 90, 90]
            }
        };
        // Left pixel x sees the point at x; right pixel x sees the front-most plane whose point
        // lies at x + d.
        let left = RgbImage::from_fn(w, h, |x, y| image::Rgb(shade(x as f64, y)));
        let right = RgbImage::from_fn(w, h, |x, y| {
            let (xl_leaf, xl_fruit) = (x as f64 + d_leaf, x as f64 + d_fruit);
            let p = if leaf_x(xl_leaf) && (60..180).contains(&y) {
                shade(xl_leaf, y)
            } else if fruit_x(xl_fruit) && (50..190).contains(&y) {
                shade(xl_fruit, y)
            } else {
                [90, 90, 90]
            };
            image::Rgb(p)
        });
        (left, right, bx, d_fruit)
    }

    #[test]
    fn the_fruit_not_the_leaf_over_it_gives_the_depth() {
        let rect = Rectification::new(&StereoCalibration::zed2_hd());
        let (left, right, bbox, d_fruit) = leaf_over_fruit(&rect);
        let pair = RectifiedPair {
            rectification: &rect,
            left: &left,
            right: &right,
        };
        let det = [Detection {
            bbox,
            class: Crop::Tomato,
            score: 1.0,
            mask: None,
        }];
        let dets = Detections {
            left: &det,
            right: None,
        };
        let want = box_centre_target(&rect, &bbox, Crop::Tomato, d_fruit, 0.5, "x").centre;
        let leaf = box_centre_target(&rect, &bbox, Crop::Tomato, d_fruit * 0.5 / 0.45, 0.5, "x");
        let z = |gate: bool| {
            let m = SiftHomography {
                foliage_gate: gate,
                ..SiftHomography::default()
            };
            let t = m.locate(&pair, &dets).remove(0).expect("a target");
            t.centre.z
        };
        // Half a pixel of disparity at 0.5 m is about 2 mm.
        let gated = z(true);
        assert!((gated - want.z).abs() < 2e-3, "{gated} vs fruit {}", want.z);
        // Without the gate the leaf's keypoints win.
        let plain = z(false);
        assert!(
            (plain - leaf.centre.z).abs() < 5e-3,
            "{plain} vs leaf {}",
            leaf.centre.z
        );
    }
}
