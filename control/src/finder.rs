//! How `harvester sim` finds its targets in a rectified pair: the detector's boxes on the left image,
//! each located by `region-fit` ([`perception::locate::region`]), as a field harvester runs; or,
//! without a model, colour regions alone ([`RegionStereo`], which needs no detector).
//!
//! Only boxes of the crop being harvested are kept: the shipped model knows all four crops, and a
//! row shows one.

use crate::runner::TargetFinder;
use drivers::crop::Crop;
use perception::detect::{Detector, DetectorConfig};
use perception::localize::RectifiedPair;
use perception::locate::region::RegionFit;
use perception::locate::{BoxPx, Detection, Detections, Localizer};
use perception::{RegionStereo, SceneLocalizer, Target3d};
use std::path::Path;

pub enum Finder {
    Colour(RegionStereo),
    Detector {
        detector: Box<Detector>,
        /// The model's index of the crop's class.
        class: usize,
        region: RegionFit,
    },
}

impl Finder {
    /// The detector of `cfg.model` for `crop`, or colour regions when there is no model. A model
    /// that cannot be loaded, or that has no class named as the crop, is an error naming both.
    pub fn new(cfg: &DetectorConfig, crop: Crop) -> Result<Self, String> {
        let Some(path) = &cfg.model else {
            return Ok(Finder::Colour(RegionStereo::default()));
        };
        let detector = Detector::load(path, cfg).map_err(|e| {
            format!("{e} (`--no-detector` finds the targets by colour regions instead)")
        })?;
        let class = class_of(&detector, path, crop)?;
        Ok(Finder::Detector {
            detector: Box::new(detector),
            class,
            region: RegionFit::default(),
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

    /// The targets of `crop` in `pair`, left camera frame; an inference failure is an error.
    fn find(&mut self, pair: &RectifiedPair<'_>, crop: Crop) -> Result<Vec<Target3d>, String> {
        match self {
            Finder::Colour(r) => Ok(r.localize(pair, crop)),
            Finder::Detector {
                detector,
                class,
                region,
            } => {
                let (found, _) = detector.detect(pair.left).map_err(|e| e.to_string())?;
                let left: Vec<Detection> = found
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
