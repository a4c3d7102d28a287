//! The localisation seam, and the first method behind it: region stereo with a sphere fit.

use crate::components::{Mask, Region};
use crate::rectify::Rectification;
use crate::segment::target_regions;
use crate::sphere_fit::fit_sphere;
use crate::target::{QualityFlag, Target3d};
use crate::zncc::{Gray, MatchParams, match_pixel};
use drivers::crop::Crop;
use image::RgbImage;
use nalgebra::{Matrix3, Point3};
use rayon::prelude::*;

/// A rectified stereo pair and the rectification that made it.
pub struct RectifiedPair<'a> {
    pub rectification: &'a Rectification,
    pub left: &'a RgbImage,
    pub right: &'a RgbImage,
}

/// Finds targets of a crop in a rectified pair and returns them in the left camera frame.
pub trait Localizer: Send + Sync {
    fn name(&self) -> &'static str;
    fn localize(&self, pair: &RectifiedPair<'_>, crop: Crop) -> Vec<Target3d>;
}

/// Colour regions, ZNCC matching of every region pixel along its row, triangulation, robust sphere fit.
///
/// Parameters were chosen on renders of the virtual row: a 7x7 window is the smallest that matches
/// reliably on the fruit textures at 0.4-0.6 m; matching every second pixel keeps a few thousand points
/// on a tomato, far more than the fit needs, at a quarter of the cost.
#[derive(Clone, Debug)]
pub struct RegionStereo {
    /// Depth range searched, metres.
    pub min_depth: f64,
    pub max_depth: f64,
    pub matching: MatchParams,
    /// Match every `step`-th pixel in x and y.
    pub step: usize,
    /// Pixels this close to the region edge are not matched: their window would straddle the
    /// target's silhouette, where the disparity jumps.
    pub edge_margin: u32,
    /// Smallest region, pixels, and fewest surface points for a fit.
    pub min_area: usize,
    pub min_points: usize,
    /// Disparity uncertainty of one match assumed for the covariance floor, pixels.
    pub sigma_disparity_px: f64,
}

impl Default for RegionStereo {
    fn default() -> Self {
        Self {
            min_depth: 0.2,
            max_depth: 1.5,
            matching: MatchParams::default(),
            step: 2,
            edge_margin: 2,
            min_area: 80,
            min_points: 30,
            sigma_disparity_px: 0.15,
        }
    }
}

/// Surface points of one region and what the fit needs to report.
struct RegionPoints {
    points: Vec<Point3<f64>>,
    matched_fraction: f64,
    bbox: [u32; 4],
    at_border: bool,
}

impl RegionStereo {
    fn region_points(
        &self,
        region: &Region,
        inner: &Mask,
        left: &Gray,
        right: &Gray,
        rect: &Rectification,
    ) -> Option<RegionPoints> {
        let d_min = (rect.f * rect.baseline / self.max_depth).floor() as i64;
        let d_max = (rect.f * rect.baseline / self.min_depth).ceil() as i64;
        let step = self.step as u32;
        let candidates: Vec<(u32, u32)> = region
            .pixels
            .iter()
            .copied()
            .filter(|&(x, y)| x % step == 0 && y % step == 0 && inner.get(x, y))
            .collect();
        if candidates.is_empty() {
            return None;
        }
        // Coarse: a full-range search on a sparse subset; its median fixes the band for the rest.
        let stride = (candidates.len() / 48).max(1);
        let mut coarse: Vec<f64> = candidates
            .iter()
            .step_by(stride)
            .filter_map(|&(x, y)| {
                match_pixel(left, right, x as usize, y as usize, d_min, d_max, &self.matching)
            })
            .map(|m| m.disparity)
            .collect();
        if coarse.len() < 3 {
            return None;
        }
        coarse.sort_by(f64::total_cmp);
        let d0 = coarse[coarse.len() / 2];
        // A target 80 mm deep spans about this many pixels of disparity at d0.
        let band = (d0 * d0 * 0.08 / (rect.f * rect.baseline)).max(6.0).ceil() as i64;
        let (lo, hi) = (d0 as i64 - band, d0 as i64 + band);
        let points: Vec<Point3<f64>> = candidates
            .iter()
            .filter_map(|&(x, y)| {
                match_pixel(left, right, x as usize, y as usize, lo, hi, &self.matching)
                    .map(|m| rect.triangulate(x as f64, y as f64, m.disparity))
            })
            .collect();
        Some(RegionPoints {
            matched_fraction: points.len() as f64 / candidates.len() as f64,
            points,
            bbox: region.bbox,
            at_border: region.touches_border(rect.width, rect.height),
        })
    }

    fn fit(&self, rp: &RegionPoints, rect: &Rectification, merged: bool) -> Option<Target3d> {
        let fit = fit_sphere(&rp.points, self.min_points)?;
        if !(0.002..=0.12).contains(&fit.radius) {
            return None;
        }
        let kept = fit.inliers.len() as f64 / rp.points.len() as f64;
        let mut flags = Vec::new();
        if fit.inliers.len() < 4 * self.min_points {
            flags.push(QualityFlag::FewPoints);
        }
        if kept * rp.matched_fraction < 0.5 {
            flags.push(QualityFlag::ManyOutliers);
        }
        if rp.at_border {
            flags.push(QualityFlag::AtImageBorder);
        }
        if merged {
            flags.push(QualityFlag::Merged);
        }
        let confidence = (kept * rp.matched_fraction.sqrt() * 0.9f64.powi(flags.len() as i32))
            .clamp(0.0, 1.0);
        Some(Target3d {
            centre: fit.centre,
            radius: fit.radius,
            covariance: fit.covariance + self.depth_floor(&fit.centre, rect),
            confidence,
            method: "region-stereo",
            flags,
            points: fit.inliers.len(),
            bbox: rp.bbox,
        })
    }

    /// sigma_Z = Z^2 / (f B) * sigma_d along the viewing direction (a floor for systematic matching
    /// error that averaging over many points does not remove).
    fn depth_floor(&self, c: &Point3<f64>, rect: &Rectification) -> Matrix3<f64> {
        let sigma_z = c.z * c.z / (rect.f * rect.baseline) * self.sigma_disparity_px;
        let view = c.coords.normalize();
        view * view.transpose() * (sigma_z * sigma_z)
    }
}

impl Localizer for RegionStereo {
    fn name(&self) -> &'static str {
        "region-stereo"
    }

    fn localize(&self, pair: &RectifiedPair<'_>, crop: Crop) -> Vec<Target3d> {
        let rect = pair.rectification;
        let (mask, regions) = target_regions(pair.left, crop, self.min_area);
        let inner = mask.erode(self.edge_margin.max(self.matching.half as u32 - 1));
        let (left, right) = rayon::join(|| Gray::from_rgb(pair.left), || Gray::from_rgb(pair.right));
        let mut parts: Vec<RegionPoints> = regions
            .par_iter()
            .filter_map(|r| self.region_points(r, &inner, &left, &right, rect))
            .collect();
        // One target seen as several regions (a leaf across it) gives nearby centres: merge their
        // points and fit again.
        let mut targets: Vec<(Target3d, usize)> = Vec::new();
        let fits: Vec<Option<Target3d>> = parts.par_iter().map(|p| self.fit(p, rect, false)).collect();
        let mut owner: Vec<Option<usize>> = vec![None; parts.len()];
        for (i, fit) in fits.into_iter().enumerate() {
            let Some(t) = fit else { continue };
            let near = targets.iter().position(|(o, _)| {
                (o.centre - t.centre).norm() < 0.6 * (o.radius + t.radius)
            });
            match near {
                Some(k) => owner[i] = Some(targets[k].1),
                None => {
                    owner[i] = Some(i);
                    targets.push((t, i));
                }
            }
        }
        let mut out = Vec::with_capacity(targets.len());
        for (t, root) in targets {
            let members: Vec<usize> = (0..parts.len()).filter(|&i| owner[i] == Some(root)).collect();
            if members.len() == 1 {
                out.push(t);
                continue;
            }
            let mut all = RegionPoints {
                points: Vec::new(),
                matched_fraction: 0.0,
                bbox: parts[root].bbox,
                at_border: false,
            };
            for &m in &members {
                let p = &mut parts[m];
                all.points.append(&mut p.points);
                all.matched_fraction += p.matched_fraction / members.len() as f64;
                all.at_border |= p.at_border;
                all.bbox = [
                    all.bbox[0].min(p.bbox[0]),
                    all.bbox[1].min(p.bbox[1]),
                    all.bbox[2].max(p.bbox[2]),
                    all.bbox[3].max(p.bbox[3]),
                ];
            }
            out.extend(self.fit(&all, rect, true).or(Some(t)));
        }
        out
    }
}
