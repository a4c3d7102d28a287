//! What the dense methods share: one disparity map over the rows the boxes cover (our SGBM, or a
//! learned stereo model through ONNX Runtime, [`DenseSource`]), and each box's target pixels (the
//! detector's instance mask, or Otsu's split of the box by the crop's colour when the detector gives
//! boxes only).

use super::otsu::segment_box;
use super::{Detection, LocateError};
use crate::localize::RectifiedPair;
use crate::sgbm::{Disparity, Planes, Sgbm};
use crate::stereo_model::StereoModel;
use image::RgbImage;
use std::sync::Arc;

/// Nearest depth the dense methods search, metres: it sets the number of disparities.
pub const MIN_DEPTH_M: f64 = 0.3;
/// SGBM block size (OpenCV's 3WAY setting of the goji paper's comparison).
const BLOCK: usize = 5;

/// Where the dense methods' disparity map comes from.
#[derive(Clone, Debug, Default)]
pub enum DenseSource {
    /// Our SGBM ([`crate::sgbm`]).
    #[default]
    Sgbm,
    /// A learned stereo model (papers 002 and 003, [`crate::stereo_model`]).
    Model(Arc<StereoModel>),
}

/// A disparity map of rows `y0..y0 + map.height()` of the rectified pair.
pub struct BandDisparity {
    pub y0: usize,
    pub map: Disparity,
}

impl BandDisparity {
    /// The disparity at rectified pixel (x, y), if valid and inside the band.
    pub fn get(&self, x: u32, y: u32) -> Option<f64> {
        let y = (y as usize).checked_sub(self.y0)?;
        if y >= self.map.height() || x as usize >= self.map.width() {
            return None;
        }
        self.map.get(x as usize, y).map(f64::from)
    }
}

fn rows(img: &RgbImage, y0: u32, y1: u32) -> RgbImage {
    image::imageops::crop_imm(img, 0, y0, img.width(), y1 - y0).to_image()
}

/// The disparity over the rows the boxes span, with a margin of two blocks: SGBM (OpenCV's
/// recommended penalties, [`Sgbm::new`]) with disparities down to [`MIN_DEPTH_M`], or the stereo
/// model on the same rows.
pub fn band_disparity(
    pair: &RectifiedPair<'_>,
    dets: &[Detection],
    source: &DenseSource,
) -> Result<BandDisparity, LocateError> {
    let (w, h) = pair.left.dimensions();
    let rect = pair.rectification;
    let margin = 2.0 * BLOCK as f64;
    let y0 = dets
        .iter()
        .map(|d| d.bbox.y1 - margin)
        .fold(f64::INFINITY, f64::min)
        .max(0.0) as u32;
    let y1 = (dets
        .iter()
        .map(|d| d.bbox.y2 + margin)
        .fold(0.0, f64::max)
        .ceil() as u32)
        .min(h);
    if y1 <= y0 + 3 {
        return Err(LocateError::BadBox);
    }
    let (l, r) = (rows(pair.left, y0, y1), rows(pair.right, y0, y1));
    let map = match source {
        DenseSource::Sgbm => {
            let d = ((rect.f * rect.baseline / MIN_DEPTH_M) / 16.0).ceil() as usize * 16;
            let sgbm = Sgbm::new(d.min(w as usize - 16), BLOCK, 3);
            sgbm.compute(&Planes::from_rgb(&l), &Planes::from_rgb(&r))
                .map_err(|e| LocateError::NoMatch(format!("dense disparity: {e}")))?
        }
        DenseSource::Model(model) => model
            .compute(&l, &r)
            .map_err(|e| LocateError::NoMatch(format!("stereo model: {e}")))?,
    };
    Ok(BandDisparity {
        y0: y0 as usize,
        map,
    })
}

/// The target pixels of a detection: its mask, or Otsu's target class inside the box.
pub fn target_pixels(pair: &RectifiedPair<'_>, det: &Detection) -> Vec<(u32, u32)> {
    if let Some(m) = &det.mask {
        return m.clone();
    }
    let b = det.bbox;
    match segment_box(pair.left, &b, det.class) {
        Some(s) => {
            let (x0, y0) = (b.x1.max(0.0) as u32, b.y1.max(0.0) as u32);
            let (x1, y1) = (b.x2 as u32, b.y2 as u32);
            (y0..=y1.min(s.mask.height - 1))
                .flat_map(|y| (x0..=x1.min(s.mask.width - 1)).map(move |x| (x, y)))
                .filter(|&(x, y)| s.mask.get(x, y))
                .collect()
        }
        None => Vec::new(),
    }
}

/// Runs `one` on every left detection over one disparity map of their rows; an error computing the
/// map is every detection's.
pub fn per_detection(
    pair: &RectifiedPair<'_>,
    dets: &[Detection],
    source: &DenseSource,
    one: impl Fn(&Detection, &BandDisparity) -> Result<crate::target::Target3d, LocateError>,
) -> Vec<Result<crate::target::Target3d, LocateError>> {
    if dets.is_empty() {
        return Vec::new();
    }
    match band_disparity(pair, dets, source) {
        Ok(map) => dets.iter().map(|d| one(d, &map)).collect(),
        Err(e) => dets.iter().map(|_| Err(e.clone())).collect(),
    }
}
