//! The depth sanity gate every method of the seam passes: a target whose depth its own box and the
//! camera rule out is a failure with its reason, never a good target.
//!
//! A box of half extent `r_px` pixels shows a target of physical radius `r` at a depth of about
//! `f r / r_px` (the pinhole model; within a few per cent for a sphere at 0.3-2 m). The crop's
//! radius range ([`radius_range`]) therefore gives a depth interval for each box; a method's depth
//! outside half its lower end to twice its upper end ([`TOLERANCE`]) is a matcher's jump (a
//! repetitive texture, a wrong peak, a fit that ran off), not a fruit of an unusual size. The half
//! extent is the larger side's half (a leaf that cuts a box short cuts one side more than the
//! other), the width's for an upright stalk, whose box is only as high as its node ring. A box cut
//! short makes the interval's upper end larger, never smaller, so occlusion does not make a true
//! depth fail. The camera adds its own bound: a target seen in both cameras lies no nearer than
//! the depth at which the box's right edge leaves the right image (`f B / x2`, rectified).

use super::{BoxPx, Detection, Detections, Localizer, LocateError};
use crate::localize::{RectifiedPair, Surface};
use crate::rectify::Rectification;
use crate::target::Target3d;
use drivers::crop::Crop;

/// How far outside the box-implied depth interval a depth may lie: 0.5 times its lower end to 2
/// times its upper end (issue 16).
pub const TOLERANCE: (f64, f64) = (0.5, 2.0);

/// The physical radius of a crop's target, metres, as the box sees it: the fruit (greenhouse
/// tomatoes from cherry to beef, 30-120 mm across; Camellia oleifera fruit 20-80 mm), the
/// cluster's envelope (goji, 16-80 mm across), or the stalk at a node (sugarcane stems about
/// 25 mm across in paper 000, 16-50 mm with the node ring over the varieties grown).
pub fn radius_range(crop: Crop) -> (f64, f64) {
    match crop {
        Crop::Tomato => (0.015, 0.060),
        Crop::Camellia => (0.010, 0.040),
        Crop::Goji => (0.008, 0.040),
        Crop::Sugarcane => (0.008, 0.025),
    }
}

/// The depths (metres, along the rectified optical axis) a target in box `b` of class `crop` may
/// lie at: the box-implied interval widened by [`TOLERANCE`], and no nearer than the camera allows.
pub fn plausible_depths(rect: &Rectification, b: &BoxPx, crop: Crop) -> (f64, f64) {
    let r_px = match Surface::of(crop) {
        Surface::UprightStalk => 0.5 * b.width(),
        Surface::Sphere | Surface::ClusterEnvelope => 0.5 * b.width().max(b.height()),
    }
    .max(0.5);
    let (r_lo, r_hi) = radius_range(crop);
    let box_lo = TOLERANCE.0 * rect.f * r_lo / r_px;
    let box_hi = TOLERANCE.1 * rect.f * r_hi / r_px;
    let camera_lo = rect.f * rect.baseline / b.x2.max(1.0);
    (box_lo.max(camera_lo), box_hi)
}

/// `result` for detection `det`, with a good target turned into [`LocateError::ImplausibleDepth`]
/// where its depth lies outside [`plausible_depths`] or is not finite.
pub fn check(
    rect: &Rectification,
    det: &Detection,
    result: Result<Target3d, LocateError>,
) -> Result<Target3d, LocateError> {
    let target = result?;
    let (lo, hi) = plausible_depths(rect, &det.bbox, det.class);
    // The depth along the rectified axis, which the box's pixel size and the disparity refer to.
    let z = (rect.r1 * target.centre).z;
    if z.is_finite() && (lo..=hi).contains(&z) && target.centre.coords.iter().all(|c| c.is_finite())
    {
        Ok(target)
    } else {
        Err(LocateError::ImplausibleDepth { z, lo, hi })
    }
}

/// A method behind the gate: its results, each checked by [`check`].
#[derive(Clone, Debug, Default)]
pub struct DepthGate<L>(pub L);

impl<L: Localizer> Localizer for DepthGate<L> {
    fn name(&self) -> &'static str {
        self.0.name()
    }

    fn locate(
        &self,
        pair: &RectifiedPair<'_>,
        dets: &Detections<'_>,
    ) -> Vec<Result<Target3d, LocateError>> {
        let results = self.0.locate(pair, dets);
        debug_assert_eq!(results.len(), dets.left.len());
        results
            .into_iter()
            .zip(dets.left)
            .map(|(r, det)| check(pair.rectification, det, r))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::locate::{METHODS, method};
    use drivers::camera::StereoCalibration;
    use image::{Rgb, RgbImage};

    fn detection(b: BoxPx, class: Crop) -> Detection {
        Detection {
            bbox: b,
            class,
            score: 1.0,
            mask: None,
        }
    }

    #[test]
    fn a_tomato_box_allows_its_depth_and_rules_out_a_far_one() {
        let rect = Rectification::new(&StereoCalibration::zed2_hd());
        // A 35 mm tomato at 0.5 m spans about 2 f r / z pixels.
        let side = 2.0 * rect.f * 0.035 / 0.5;
        let b = BoxPx {
            x1: 600.0,
            y1: 300.0,
            x2: 600.0 + side,
            y2: 300.0 + side,
        };
        let (lo, hi) = plausible_depths(&rect, &b, Crop::Tomato);
        assert!(lo < 0.25 && hi > 1.0 && hi < 2.0, "{lo}-{hi}");
        let target = |z: f64| Target3d {
            centre: rect.r1.inverse() * nalgebra::Point3::new(0.0, 0.0, z),
            radius: 0.035,
            covariance: nalgebra::Matrix3::identity() * 1e-6,
            confidence: 1.0,
            method: "test",
            flags: Vec::new(),
            points: 1,
            bbox: [600, 300, 649, 349],
        };
        let det = detection(b, Crop::Tomato);
        assert!(check(&rect, &det, Ok(target(0.5))).is_ok());
        for z in [79.0, 0.05, f64::NAN] {
            assert!(
                matches!(
                    check(&rect, &det, Ok(target(z))),
                    Err(LocateError::ImplausibleDepth { .. })
                ),
                "z {z} passed"
            );
        }
        // A box cut short by a leaf (a third of its width gone) still allows the true depth.
        let cut = BoxPx {
            x2: b.x1 + side * 2.0 / 3.0,
            ..b
        };
        assert!(check(&rect, &detection(cut, Crop::Tomato), Ok(target(0.5))).is_ok());
    }

    /// A rectified pair whose whole view is one texture repeating every 32 px along the rows,
    /// the right image the left one shifted by 168 px (a tomato at 0.5 m): every disparity
    /// 8 + 32 k matches as well as the true one, and the small ones put the target metres away.
    fn repetitive_pair(rect: &Rectification) -> (RgbImage, RgbImage) {
        const PERIOD: u32 = 32;
        let texel = |x: i64, y: u32| {
            let k = (x.rem_euclid(PERIOD as i64) as u32)
                .wrapping_mul(0x9E37_79B9)
                .wrapping_add((y / 3).wrapping_mul(0x85EB_CA6B));
            let h = (k ^ (k >> 15)).wrapping_mul(0x2C1B_3C6D);
            let v = 60 + ((h >> 24) % 140) as u8;
            Rgb([v.saturating_add(50), v / 3, v / 4])
        };
        let left = RgbImage::from_fn(rect.width, rect.height, |x, y| texel(x as i64, y));
        let right = RgbImage::from_fn(rect.width, rect.height, |x, y| texel(x as i64 + 168, y));
        (left, right)
    }

    #[test]
    fn no_method_returns_a_good_target_outside_its_box_depths_on_a_repetitive_pair() {
        let rect = Rectification::new(&StereoCalibration::zed2_hd());
        let (left, right) = repetitive_pair(&rect);
        let pair = RectifiedPair {
            rectification: &rect,
            left: &left,
            right: &right,
        };
        let side = 2.0 * rect.f * 0.035 / 0.5;
        let boxes: Vec<BoxPx> = [(500.0, 250.0), (800.0, 400.0), (300.0, 450.0)]
            .iter()
            .map(|&(x, y)| BoxPx {
                x1: x,
                y1: y,
                x2: x + side,
                y2: y + side,
            })
            .collect();
        let dets_l: Vec<Detection> = boxes.iter().map(|&b| detection(b, Crop::Tomato)).collect();
        let dets_r: Vec<Detection> = boxes
            .iter()
            .map(|b| detection(b.shifted(168.0), Crop::Tomato))
            .collect();
        let dets = Detections {
            left: &dets_l,
            right: Some(&dets_r),
        };
        let ungated: Vec<Box<dyn Localizer>> = vec![
            Box::new(crate::locate::dense::DenseDepth::default()),
            Box::new(crate::locate::census::CensusMatch::default()),
            Box::new(crate::locate::lbp_ncc::LbpNcc::default()),
            Box::new(crate::locate::sphere::SphereCloud::default()),
        ];
        let jumped: usize = ungated
            .iter()
            .map(|m| {
                let out = m.locate(&pair, &dets);
                out.iter()
                    .zip(&dets_l)
                    .filter(|(r, d)| {
                        r.as_ref().is_ok_and(|t| {
                            let (lo, hi) = plausible_depths(&rect, &d.bbox, d.class);
                            let z = (rect.r1 * t.centre).z;
                            eprintln!("{} ungated: z {z:.3} m", m.name());
                            !(lo..=hi).contains(&z)
                        })
                    })
                    .count()
            })
            .sum();
        assert!(jumped > 0, "the pair made no matcher jump");
        let mut refused = 0;
        for name in METHODS {
            let m = method(name).unwrap();
            for (r, d) in m.locate(&pair, &dets).iter().zip(&dets_l) {
                let (lo, hi) = plausible_depths(&rect, &d.bbox, d.class);
                match r {
                    Ok(t) => {
                        let z = (rect.r1 * t.centre).z;
                        assert!((lo..=hi).contains(&z), "{name}: good target at z {z} m");
                    }
                    Err(LocateError::ImplausibleDepth { .. }) => refused += 1,
                    Err(_) => {}
                }
            }
        }
        assert!(refused >= jumped, "{refused} refused, {jumped} jumps");
    }
}
