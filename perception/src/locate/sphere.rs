//! `sphere-fit`: the tomato paper's (003) point-cloud pipeline: the target's points from the dense
//! disparity inside its mask, voxel downsampling, local-outlier-factor removal, and a least-squares
//! sphere fit for centre and radius.
//!
//! The paper's masks come from YOLOv5n-seg; with boxes only, Otsu's split of the box by the crop's
//! colour stands in ([`super::cloud::target_pixels`]). The crop's surface decides the fit, as in the
//! harvester's region stereo ([`crate::localize::Surface`]): a sphere for fruit and cluster envelopes,
//! a cylinder along the image vertical for a sugarcane node. Chosen by measurement on the virtual
//! row: 2 mm voxels (1 mm kept the matcher's streaks, 4 mm left too few points on a 12 mm node), LOF
//! over 10 neighbours with 1.5 as the outlier threshold (the usual choice; 2.0 kept leaf edges).

use super::cloud::{BandDisparity, DenseSource, per_detection, target_pixels};
use super::uncertainty::add_along;
use super::{Detection, Detections, Localizer, LocateError, radius_from_box, surface_to_centre};
use crate::components::Mask;
use crate::localize::{RectifiedPair, Surface};
use crate::sphere_fit::{RadiusPrior, Start, fit_cylinder, fit_sphere};
use crate::target::{QualityFlag, Target3d};
use kiddo::{KdTree, SquaredEuclidean};
use nalgebra::{Point3, Vector3};
use std::collections::HashMap;

/// Isotropic model error of a fit to SGBM points, metres (the note in `one`).
const MODEL_SIGMA_M: f64 = 0.005;

/// Parameters of the point-cloud pipeline.
#[derive(Clone, Debug)]
pub struct SphereCloud {
    pub voxel_m: f64,
    pub lof_neighbours: usize,
    pub lof_threshold: f64,
    pub min_points: usize,
    /// Disparity uncertainty of one match, pixels: the floor of the depth uncertainty that averaging
    /// over points does not remove.
    pub sigma_disparity_px: f64,
    /// Weight of the box's radius as a prior, per point of the cloud.
    pub radius_prior_weight: f64,
    /// Mask pixels this close to its edge are left out.
    pub edge_margin_px: u32,
    /// The disparity map: SGBM, or a learned stereo model (the paper's RAFT-Stereo).
    pub source: DenseSource,
}

impl Default for SphereCloud {
    fn default() -> Self {
        Self {
            voxel_m: 0.002,
            lof_neighbours: 10,
            lof_threshold: 1.5,
            min_points: 20,
            sigma_disparity_px: 0.15,
            radius_prior_weight: 1.0,
            edge_margin_px: 3,
            source: DenseSource::Sgbm,
        }
    }
}

/// The mean point of each occupied voxel.
pub fn voxel_downsample(points: &[Point3<f64>], size: f64) -> Vec<Point3<f64>> {
    let mut cells: HashMap<(i64, i64, i64), (Vector3<f64>, usize)> = HashMap::new();
    for p in points {
        let key = (
            (p.x / size).floor() as i64,
            (p.y / size).floor() as i64,
            (p.z / size).floor() as i64,
        );
        let e = cells.entry(key).or_insert((Vector3::zeros(), 0));
        e.0 += p.coords;
        e.1 += 1;
    }
    let mut out: Vec<(_, Point3<f64>)> = cells
        .into_iter()
        .map(|(k, (sum, n))| (k, Point3::from(sum / n as f64)))
        .collect();
    // Deterministic order, whatever the hash map's.
    out.sort_by_key(|(k, _)| *k);
    out.into_iter().map(|(_, p)| p).collect()
}

/// The local outlier factor of every point over its `k` nearest neighbours (Breunig et al. 2000):
/// near 1 inside a cluster, well above 1 for a point in a sparser neighbourhood than its neighbours'.
pub fn local_outlier_factors(points: &[Point3<f64>], k: usize) -> Vec<f64> {
    let n = points.len();
    if n <= k {
        return vec![1.0; n];
    }
    let mut tree: KdTree<f64, 3> = KdTree::new();
    for (i, p) in points.iter().enumerate() {
        tree.add(&[p.x, p.y, p.z], i as u64);
    }
    // Neighbours (excluding the point itself) and their distances.
    let neighbours: Vec<Vec<(usize, f64)>> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            tree.nearest_n::<SquaredEuclidean>(&[p.x, p.y, p.z], k + 1)
                .into_iter()
                .filter(|nb| nb.item as usize != i)
                .take(k)
                .map(|nb| (nb.item as usize, nb.distance.sqrt()))
                .collect()
        })
        .collect();
    let k_distance: Vec<f64> = neighbours
        .iter()
        .map(|nb| nb.last().map_or(0.0, |x| x.1))
        .collect();
    let lrd: Vec<f64> = neighbours
        .iter()
        .map(|nb| {
            let reach: f64 = nb.iter().map(|&(j, d)| d.max(k_distance[j])).sum();
            nb.len() as f64 / reach.max(1e-12)
        })
        .collect();
    neighbours
        .iter()
        .enumerate()
        .map(|(i, nb)| {
            let s: f64 = nb.iter().map(|&(j, _)| lrd[j]).sum();
            s / (nb.len() as f64 * lrd[i].max(1e-12))
        })
        .collect()
}

impl SphereCloud {
    fn one(
        &self,
        pair: &RectifiedPair<'_>,
        det: &Detection,
        map: &BandDisparity,
    ) -> Result<Target3d, LocateError> {
        let rect = pair.rectification;
        // Off the silhouette: a block-matcher's disparities bleed across it by about half a block.
        let pixels = target_pixels(pair, det);
        let mut mask = Mask::new(pair.left.width(), pair.left.height());
        for &(x, y) in &pixels {
            mask.data[(y * mask.width + x) as usize] = true;
        }
        let inner = mask.erode(self.edge_margin_px);
        let raw: Vec<Point3<f64>> = pixels
            .into_iter()
            .filter(|&(x, y)| inner.get(x, y))
            .filter_map(|(x, y)| {
                map.get(x, y)
                    .filter(|d| *d > 0.0)
                    .map(|d| rect.triangulate(x as f64, y as f64, d))
            })
            .collect();
        let cloud = voxel_downsample(&raw, self.voxel_m);
        let lof = local_outlier_factors(&cloud, self.lof_neighbours);
        let kept: Vec<Point3<f64>> = cloud
            .iter()
            .zip(&lof)
            .filter(|(_, l)| **l <= self.lof_threshold)
            .map(|(p, _)| *p)
            .collect();
        if kept.len() < self.min_points {
            return Err(LocateError::NoMatch(format!(
                "{} points after voxel and LOF filtering, fewer than {}",
                kept.len(),
                self.min_points
            )));
        }
        // Start behind the surface: the box-derived radius beyond the median point, along its ray.
        let mut zs: Vec<f64> = kept.iter().map(|p| p.coords.norm()).collect();
        zs.sort_by(f64::total_cmp);
        let median_range = zs[zs.len() / 2];
        let front = kept
            .iter()
            .min_by(|a, b| {
                (a.coords.norm() - median_range)
                    .abs()
                    .total_cmp(&(b.coords.norm() - median_range).abs())
            })
            .copied()
            .ok_or(LocateError::BadBox)?;
        let r0 = radius_from_box(&det.bbox, median_range, rect.f, det.class);
        let start = Start {
            centre: surface_to_centre(&front, r0),
            radius: r0,
        };
        // SGBM's block aggregation flattens a fruit's front into near-fronto-parallel steps, so a
        // free radius runs away on a shallow cap: the box's radius holds it as a soft prior.
        let prior = Some(RadiusPrior {
            radius: r0,
            weight: self.radius_prior_weight * kept.len() as f64,
        });
        let fit = match Surface::of(det.class) {
            Surface::UprightStalk => {
                let axis = rect.r1.inverse() * Vector3::y();
                fit_cylinder(&kept, &axis, self.min_points, prior, Some(start))
            }
            Surface::Sphere | Surface::ClusterEnvelope => {
                fit_sphere(&kept, self.min_points, prior, Some(start))
            }
        }
        .ok_or_else(|| LocateError::NoMatch("the surface fit did not converge".into()))?;
        // A fit that left its start by more than the target's size has slid along a shallow cap
        // or onto a leaf: no target.
        if (fit.centre - start.centre).norm() > r0.max(0.01) {
            return Err(LocateError::NoMatch(format!(
                "the fit moved {:.1} mm from its start, more than the target's radius",
                (fit.centre - start.centre).norm() * 1e3
            )));
        }
        if !(0.002..=0.12).contains(&fit.radius) {
            return Err(LocateError::NoMatch(format!(
                "fitted radius {:.1} mm is not a target's",
                fit.radius * 1e3
            )));
        }
        let z = fit.centre.z;
        let sigma_z = z * z / (rect.f * rect.baseline) * self.sigma_disparity_px;
        let cov = add_along(&fit.covariance, &fit.centre.coords, sigma_z);
        // What the points' scatter does not show: SGBM's pixel locking and block aggregation flatten
        // the front, which biases the fitted centre by millimetres (measured on the virtual row,
        // `harvester bench localize`: median errors 3-9 mm against the fit's own sub-millimetre
        // covariance). The paper's RAFT-Stereo disparities do not have this; a learned stereo model
        // through the ONNX seam (`source`, [`crate::stereo_model`]) is the way to better clouds.
        let cov = cov + nalgebra::Matrix3::identity() * (MODEL_SIGMA_M * MODEL_SIGMA_M);
        let mut flags = Vec::new();
        if fit.inliers.len() < 4 * self.min_points {
            flags.push(QualityFlag::FewPoints);
        }
        if (kept.len() as f64) < 0.7 * cloud.len() as f64 {
            flags.push(QualityFlag::ManyOutliers);
        }
        let b = det.bbox;
        Ok(Target3d {
            centre: fit.centre,
            radius: fit.radius,
            covariance: cov,
            confidence: (fit.inliers.len() as f64 / cloud.len().max(1) as f64).clamp(0.0, 1.0),
            method: "sphere-fit",
            flags,
            points: fit.inliers.len(),
            bbox: [b.x1 as u32, b.y1 as u32, b.x2 as u32, b.y2 as u32],
        })
    }
}

impl Localizer for SphereCloud {
    fn name(&self) -> &'static str {
        "sphere-fit"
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lof_singles_out_a_point_away_from_a_dense_patch() {
        let mut pts: Vec<Point3<f64>> = (0..100)
            .map(|i| Point3::new((i % 10) as f64 * 0.002, (i / 10) as f64 * 0.002, 0.5))
            .collect();
        pts.push(Point3::new(0.05, 0.05, 0.53));
        let lof = local_outlier_factors(&pts, 10);
        assert!(lof[100] > 3.0, "{}", lof[100]);
        assert!(lof[..100].iter().all(|l| *l < 1.5));
    }

    #[test]
    fn voxels_average_their_points() {
        let pts = [
            Point3::new(0.0005, 0.0005, 0.5005),
            Point3::new(0.0015, 0.0015, 0.5015),
            Point3::new(0.0105, 0.0, 0.5),
        ];
        let v = voxel_downsample(&pts, 0.002);
        assert_eq!(v.len(), 2);
        assert!((v[0].x - 0.001).abs() < 1e-12);
    }
}
