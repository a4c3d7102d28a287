//! How `harvester sim` finds its targets in a rectified pair: the detector's boxes on the left image,
//! each located by `region-fit` ([`perception::locate::region`]) behind the depth gate
//! ([`perception::locate::depth_gate`]), as a field harvester runs; or,
//! without a model, colour regions alone ([`RegionStereo`], which needs no detector).
//!
//! Only boxes of the crop being harvested are kept: the shipped model knows all four crops, and a
//! row shows one.

use crate::remeasure::Expected;
use crate::runner::TargetFinder;
use drivers::crop::Crop;
use perception::Rectification;
use perception::detect::coco::iou;
use perception::detect::{Detector, DetectorConfig};
use perception::localize::RectifiedPair;
use perception::locate::depth_gate::DepthGate;
use perception::locate::region::{MIN_IOU, RegionFit};
use perception::locate::{BoxPx, Detection, Detections, Localizer};
use perception::{RegionStereo, SceneLocalizer, Target3d};
use std::path::Path;

pub enum Finder {
    Colour(RegionStereo),
    Detector {
        detector: Box<Detector>,
        /// The model's index of the crop's class.
        class: usize,
        /// How each box is located, behind the depth gate: `region-fit` in a run, any method of the
        /// seam in a replay.
        region: Box<dyn Localizer>,
    },
}

impl Finder {
    /// The detector of `cfg.model` for `crop`, or colour regions when there is no model. A model
    /// that cannot be loaded, or that has no class named as the crop, is an error naming both.
    pub fn new(cfg: &DetectorConfig, crop: Crop) -> Result<Self, String> {
        Self::with_method(cfg, crop, None)
    }

    /// As [`Finder::new`], each box located by `method` (a name of [`perception::locate::METHODS`];
    /// `None` is `region-fit`). A method needs the detector's boxes: without a model it is an error.
    pub fn with_method(
        cfg: &DetectorConfig,
        crop: Crop,
        method: Option<&str>,
    ) -> Result<Self, String> {
        let region: Box<dyn Localizer> = match method {
            None => Box::new(DepthGate(RegionFit::default())),
            Some(name) => perception::locate::method(name).ok_or_else(|| {
                format!(
                    "method {name:?}: unknown (expected one of: {})",
                    perception::locate::METHODS.join(", ")
                )
            })?,
        };
        let Some(path) = &cfg.model else {
            if let Some(name) = method {
                return Err(format!(
                    "method {name:?} locates the detector's boxes: it needs a detector model"
                ));
            }
            return Ok(Finder::Colour(RegionStereo::default()));
        };
        let detector = Detector::load(path, cfg).map_err(|e| {
            format!("{e} (`--no-detector` finds the targets by colour regions instead)")
        })?;
        let class = class_of(&detector, path, crop)?;
        Ok(Finder::Detector {
            detector: Box::new(detector),
            class,
            region,
        })
    }
}

impl TargetFinder for Finder {
    fn name(&self) -> String {
        match self {
            Finder::Colour(r) => r.name().to_string(),
            Finder::Detector {
                detector, region, ..
            } => {
                let file = detector
                    .path()
                    .file_name()
                    .map_or_else(String::new, |f| f.to_string_lossy().into_owned());
                format!("detector {file} + {}", region.name())
            }
        }
    }

    /// The targets of `crop` in `pair`, left camera frame; an inference failure is an error. Colour
    /// regions find every target themselves; behind the detector, an expected target that no box
    /// covers well gets its projected box as one more detection.
    fn find(
        &mut self,
        pair: &RectifiedPair<'_>,
        crop: Crop,
        expected: Option<&Expected>,
    ) -> Result<Vec<Target3d>, String> {
        match self {
            Finder::Colour(r) => Ok(r.localize(pair, crop)),
            Finder::Detector {
                detector,
                class,
                region,
            } => {
                let (found, _) = detector.detect(pair.left).map_err(|e| e.to_string())?;
                let mut left: Vec<Detection> = found
                    .into_iter()
                    .filter(|d| d.class == *class)
                    .map(|d| Detection {
                        bbox: BoxPx {
                            x1: d.bbox[0],
                            y1: d.bbox[1],
                            x2: d.bbox[2],
                            y2: d.bbox[3],
                        },
                        class: crop,
                        score: d.score,
                        mask: None,
                    })
                    .collect();
                if let Some(b) = expected.and_then(|e| expected_box(pair.rectification, e))
                    && !left
                        .iter()
                        .any(|d| iou(&corners(&d.bbox), &corners(&b)) >= MIN_IOU)
                {
                    left.push(Detection {
                        bbox: b,
                        class: crop,
                        score: 0.0,
                        mask: None,
                    });
                }
                let dets = Detections {
                    left: &left,
                    right: None,
                };
                // A box that region-fit cannot place is a target not found, as a missed detection.
                Ok(region
                    .locate(pair, &dets)
                    .into_iter()
                    .filter_map(Result::ok)
                    .collect())
            }
        }
    }
}

/// The box of an expected target in the rectified left image: its sphere's outline, clipped to
/// the image; `None` if it is behind the camera or outside the image.
fn expected_box(rect: &Rectification, e: &Expected) -> Option<BoxPx> {
    let c = e.centre.point();
    let (u, v) = rect.project_left(&c)?;
    let r = rect.f * e.radius / c.coords.norm();
    let (w, h) = (f64::from(rect.width), f64::from(rect.height));
    let b = BoxPx {
        x1: (u - r).max(0.0),
        y1: (v - r).max(0.0),
        x2: (u + r).min(w),
        y2: (v + r).min(h),
    };
    (b.x2 > b.x1 && b.y2 > b.y1).then_some(b)
}

fn corners(b: &BoxPx) -> [f64; 4] {
    [b.x1, b.y1, b.x2, b.y2]
}

fn class_of(detector: &Detector, path: &Path, crop: Crop) -> Result<usize, String> {
    detector
        .names()
        .iter()
        .position(|n| n.parse::<Crop>().is_ok_and(|c| c == crop))
        .ok_or_else(|| {
            format!(
                "{}: the model's classes {:?} have none named {}",
                path.display(),
                detector.names(),
                crop.name()
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::StereoCalibration;
    use handeye::Point;

    #[test]
    fn an_expected_target_is_boxed_by_its_outline_and_clipped_to_the_image() {
        let rect = Rectification::new(&StereoCalibration::zed2_hd());
        let (u, v) = rect
            .project_left(&nalgebra::Point3::new(0.0, 0.0, 0.3))
            .unwrap();
        let ahead = Expected {
            centre: Point::new(0.0, 0.0, 0.3),
            radius: 0.03,
        };
        let b = expected_box(&rect, &ahead).unwrap();
        let r = rect.f * 0.1;
        assert!(
            (b.x1 - (u - r)).abs() < 1e-9 && (b.x2 - (u + r)).abs() < 1e-9,
            "{b:?}"
        );
        assert!(
            (b.y1 - (v - r)).abs() < 1e-9 && (b.y2 - (v + r)).abs() < 1e-9,
            "{b:?}"
        );
        // Half out of the image at the top: clipped at row 0.
        let high = Expected {
            centre: Point::new(0.0, -v * 0.3 / rect.f, 0.3),
            ..ahead
        };
        let b = expected_box(&rect, &high).unwrap();
        let (_, v_high) = rect.project_left(&high.centre.point()).unwrap();
        let r_high = rect.f * 0.03 / high.centre.coords().norm();
        assert!(v_high - r_high < 0.0, "the outline crosses row 0");
        assert!(
            b.y1 == 0.0 && (b.y2 - (v_high + r_high)).abs() < 1e-9,
            "{b:?}"
        );
        let behind = Expected {
            centre: Point::new(0.0, 0.0, -0.3),
            ..ahead
        };
        assert_eq!(expected_box(&rect, &behind), None);
    }
}
