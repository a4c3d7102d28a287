//! `dense`: the goji paper's (002) way: a dense disparity map, and a robust depth at the target.
//!
//! The map is our SGBM ([`crate::sgbm`]) or, as the paper's CREStereo and UniMatch, a learned stereo
//! model exported to ONNX ([`crate::stereo_model`], `--stereo-model`). At the target, every
//! target pixel of the box core (the middle of the box, where the surface faces the camera) gives,
//! with the radius from the box, an implied centre range along the box-centre ray: the pixel's range
//! plus the depth of the surface behind it, sqrt(r^2 - rho^2) for a lateral offset rho (horizontal
//! only for an upright stalk). The median of those ranges is the centre's, their spread (1.4826 MAD
//! over the effective number of independent pixels, one a matching block) its uncertainty. A plain
//! median depth would put every fruit's centre short by the shape of its front.

use super::cloud::{BandDisparity, DenseSource, per_detection, target_pixels};
use super::uncertainty::add_along;
use super::{
    Detections, Localizer, LocateError, box_centre_sigma_px, box_radius_sigma, radius_from_box,
};
use crate::localize::{RectifiedPair, Surface};
use crate::target::{QualityFlag, Target3d};
use nalgebra::{Matrix3, Point3, Vector3};

/// Parameters of the dense method.
#[derive(Clone, Debug)]
pub struct DenseDepth {
    /// Share of the box (each side) that is its core.
    pub core: f64,
    /// Fewest valid core pixels for a depth.
    pub min_pixels: usize,
    /// The disparity map: SGBM, or a learned stereo model.
    pub source: DenseSource,
}

impl Default for DenseDepth {
    fn default() -> Self {
        Self {
            core: 0.6,
            min_pixels: 20,
            source: DenseSource::Sgbm,
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

impl DenseDepth {
    fn one(
        &self,
        pair: &RectifiedPair<'_>,
        det: &super::Detection,
        map: &BandDisparity,
    ) -> Result<Target3d, LocateError> {
        let rect = pair.rectification;
        let b = det.bbox;
        let (bcx, bcy) = b.centre();
        let (hw, hh) = (0.5 * self.core * b.width(), 0.5 * self.core * b.height());
        let core: Vec<(u32, u32, f64)> = target_pixels(pair, det)
            .into_iter()
            .filter(|&(x, y)| (x as f64 - bcx).abs() <= hw && (y as f64 - bcy).abs() <= hh)
            .filter_map(|(x, y)| map.get(x, y).filter(|d| *d > 0.0).map(|d| (x, y, d)))
            .collect();
        if core.len() < self.min_pixels {
            return Err(LocateError::NoMatch(format!(
                "{} valid core pixels, fewer than {}",
                core.len(),
                self.min_pixels
            )));
        }
        let mut ds: Vec<f64> = core.iter().map(|c| c.2).collect();
        let z_surface = rect.depth(median(&mut ds));
        let radius = radius_from_box(&b, z_surface, rect.f, det.class);
        // The box-centre ray in the rectified frame.
        let dir = Vector3::new((bcx - rect.cx) / rect.f, (bcy - rect.cy) / rect.f, 1.0).normalize();
        let stalk = Surface::of(det.class) == Surface::UprightStalk;
        let mut ranges: Vec<f64> = core
            .iter()
            .filter_map(|&(x, y, d)| {
                let z = rect.depth(d);
                let p = Vector3::new(
                    (x as f64 - rect.cx) * z / rect.f,
                    (y as f64 - rect.cy) * z / rect.f,
                    z,
                );
                let along = p.dot(&dir);
                let rho = if stalk {
                    (x as f64 - bcx).abs() * z / rect.f
                } else {
                    (p - dir * along).norm()
                };
                (rho < radius).then(|| along + (radius * radius - rho * rho).sqrt())
            })
            .collect();
        if ranges.len() < self.min_pixels {
            return Err(LocateError::NoMatch(
                "too few core pixels on the target".into(),
            ));
        }
        let range = median(&mut ranges);
        let mut dev: Vec<f64> = ranges.iter().map(|r| (r - range).abs()).collect();
        let spread = 1.4826 * median(&mut dev);
        let n_eff = (ranges.len() as f64 / 25.0).max(1.0);
        let sigma_range = spread / n_eff.sqrt();
        let centre_rect = dir * range;
        let r1_inv = rect.r1.inverse();
        let centre = Point3::from(r1_inv * centre_rect);
        // Lateral: the box centre's uncertainty at the target's depth; along the ray: the spread.
        let lateral = box_centre_sigma_px(&b) * centre_rect.z / rect.f;
        let ray = r1_inv * dir;
        let cov = Matrix3::identity() * (lateral * lateral);
        let cov = add_along(&cov, &ray, sigma_range);
        let cov = add_along(&cov, &ray, box_radius_sigma(radius, centre_rect.z, rect.f));
        let mut flags = Vec::new();
        if ranges.len() < 4 * self.min_pixels {
            flags.push(QualityFlag::FewPoints);
        }
        Ok(Target3d {
            centre,
            radius,
            covariance: cov,
            confidence: (ranges.len() as f64 / core.len() as f64).clamp(0.0, 1.0),
            method: "dense",
            flags,
            points: ranges.len(),
            bbox: [b.x1 as u32, b.y1 as u32, b.x2 as u32, b.y2 as u32],
        })
    }
}

impl Localizer for DenseDepth {
    fn name(&self) -> &'static str {
        "dense"
    }

    fn locate(
        &self,
        pair: &RectifiedPair<'_>,
        dets: &Detections<'_>,
    ) -> Vec<Result<Target3d, LocateError>> {
        per_detection(pair, dets.left, &self.source, |d, map| {
            self.one(pair, d, map)
        })
    }
}
