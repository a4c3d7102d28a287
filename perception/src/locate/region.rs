//! `region-fit`: the harvester's own region stereo ([`crate::localize::RegionStereo`]: colour regions,
//! ZNCC along rows with a left-right check, pooling of pieces split by leaves, and a fit of the
//! crop's surface: ellipsoid, cluster envelope or upright cylinder) behind the detection seam.
//!
//! The region matcher finds its targets itself; the detections pick which of them are wanted: each box
//! takes the fitted target whose region box overlaps it most (intersection over union at least
//! [`MIN_IOU`]). Where the crop's colour rule does not hold for a box (its target fails the rule or
//! its surroundings pass it: a half-ripe fruit, a ground of the fruit's hue, a shifted white
//! balance) or no fitted region overlaps it, the box's own colour model finds the region
//! ([`crate::box_segment`]): on the shifted row (seeds 101-110) this took region-fit's failures
//! from 83 to 0 of 120 Camellia and from 9 to 0 of 120 tomatoes, and left the nominal row's figures
//! as they were (mean, p95 and two-sigma share to three decimals).

use super::{Detections, Localizer, LocateError};
use crate::detect::coco::iou;
use crate::localize::{RectifiedPair, RegionStereo};
use crate::target::Target3d;
use crate::zncc::Gray;
use drivers::crop::Crop;

/// Least overlap of a detection with a fitted target's region box.
pub const MIN_IOU: f64 = 0.5;

/// The fit's model error, metres, added isotropically to its covariance: what the points' own
/// scatter does not show (a fruit is no exact ellipsoid, a cluster envelope is no shell, a node ring
/// is no cylinder). Measured as the error spread of `harvester bench localize --scenes 40` that the
/// fit's covariance left uncovered, per crop; for the fruits' ellipsoid fit (with its 0.03 px depth
/// floor) also on seeds 101-120: within two sigma, tomato 96 % of seeds 1-40 and 93 % of 101-120,
/// camellia 95 % of both; for the node ring's cylinder fit with its 3 px edge margin, sugarcane 97 %
/// of seeds 101-120 and 95 % of 121-140 (92 % of 1-40); for the cluster envelope, goji 94 % of seeds
/// 101-140 and 93 % of 1-40 (1.1, 1.4 and 1.8 mm gave 83, 91 and 96 % of 101-140): the envelope's
/// depth follows the front-most berry's tip, which strays by a berry's spread in shell distance and
/// size from the mean the truth takes.
fn model_sigma(crop: Crop) -> f64 {
    match crop {
        Crop::Tomato => 0.05e-3,
        Crop::Goji => 1.6e-3,
        Crop::Sugarcane => 0.8e-3,
        Crop::Camellia => 0.15e-3,
    }
}

/// Whether a colour region with box `r` (x0, y0, x1, y1, inclusive) can be part of a target that
/// one of `boxes` (x1, y1, x2, y2) takes: it reaches into the box, and its own box is not so large
/// that the target's, which holds it, misses [`MIN_IOU`] with that box (the overlap of two boxes is
/// at most the smaller one's area). What fails both is ground or foliage of the fruit's colour
/// (three regions in four on the shifted row: 415 fits for 120 Camellia boxes, seeds 101-110),
/// matched and fitted for nothing, and when pooled with a fruit's pieces it would spoil their
/// target's box.
fn could_be_in_a_box([x0, y0, x1, y1]: [u32; 4], boxes: &[[f64; 4]]) -> bool {
    let [x0, y0, x1, y1] = [x0, y0, x1 + 1, y1 + 1].map(f64::from);
    let area = (x1 - x0) * (y1 - y0);
    boxes.iter().any(|b| {
        let inside = x0 < b[2] && x1 > b[0] && y0 < b[3] && y1 > b[1];
        inside && MIN_IOU * area <= (b[2] - b[0]) * (b[3] - b[1])
    })
}

/// Region stereo gated by the detections.
#[derive(Clone, Debug, Default)]
pub struct RegionFit {
    pub region: RegionStereo,
}

impl Localizer for RegionFit {
    fn name(&self) -> &'static str {
        "region-fit"
    }

    fn locate(
        &self,
        pair: &RectifiedPair<'_>,
        dets: &Detections<'_>,
    ) -> Vec<Result<Target3d, LocateError>> {
        let (left, right) = Gray::pair(pair.left, pair.right);
        let gray = (&left, &right);
        let mut found: Vec<(Crop, Vec<Target3d>)> = Vec::new();
        for d in dets.left {
            if !found.iter().any(|(c, _)| *c == d.class) {
                let boxes: Vec<[f64; 4]> = dets
                    .left
                    .iter()
                    .filter(|e| e.class == d.class)
                    .map(|e| e.bbox.corners())
                    .collect();
                let wanted = |r: [u32; 4]| could_be_in_a_box(r, &boxes);
                let targets = self
                    .region
                    .localize_near(pair, gray, d.class, Some(&wanted));
                found.push((d.class, targets));
            }
        }
        // One to one, the largest overlaps first, so that a box between two fruit does not take its
        // neighbour's fit before the neighbour's own box does.
        let mut pairs: Vec<(f64, usize, usize, usize)> = Vec::new();
        for (j, d) in dets.left.iter().enumerate() {
            let k = found.iter().position(|(c, _)| *c == d.class).unwrap_or(0);
            let b = d.bbox.corners();
            for (i, t) in found[k].1.iter().enumerate() {
                let tb = t.bbox.map(f64::from);
                let o = iou(&b, &[tb[0], tb[1], tb[2] + 1.0, tb[3] + 1.0]);
                if o >= MIN_IOU {
                    pairs.push((o, j, k, i));
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut out: Vec<Result<Target3d, LocateError>> = dets
            .left
            .iter()
            .map(|_| {
                Err(LocateError::NoMatch(
                    "no fitted target region overlaps the box".into(),
                ))
            })
            .collect();
        let mut taken: Vec<Vec<bool>> = found.iter().map(|(_, t)| vec![false; t.len()]).collect();
        for (_, j, k, i) in pairs {
            if out[j].is_ok() || taken[k][i] {
                continue;
            }
            taken[k][i] = true;
            let mut t = found[k].1[i].clone();
            t.method = "region-fit";
            let s = model_sigma(dets.left[j].class);
            t.covariance += nalgebra::Matrix3::identity() * (s * s);
            out[j] = Ok(t);
        }
        // Where the crop's colour rule gave no region for a box (its target fails the rule, or its
        // ground passes it and merges with it), the box's own colour model finds the region, which
        // must fill the box as a rule region must. Boxes the rule served keep its region: where both
        // were tried, the box model's was the worse on the nominal row (a touching neighbour of the
        // same colour joins it; a goji cluster's gaps split it).
        for (j, d) in dets.left.iter().enumerate() {
            if out[j].is_ok() {
                continue;
            }
            let b = d.bbox.corners();
            let Some(mut t) = self.region.localize_box(pair, gray, d.class, b) else {
                continue;
            };
            let tb = t.bbox.map(f64::from);
            if iou(&b, &[tb[0], tb[1], tb[2] + 1.0, tb[3] + 1.0]) >= MIN_IOU {
                t.method = "region-fit";
                let s = model_sigma(d.class);
                t.covariance += nalgebra::Matrix3::identity() * (s * s);
                out[j] = Ok(t);
            }
        }
        out
    }
}
