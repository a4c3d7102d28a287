//! Region stereo with a surface fit: the harvester's own localisation, which finds its targets by
//! colour without a detector ([`SceneLocalizer`]); behind the detection seam it is `region-fit`
//! ([`crate::locate::region`]).

use crate::box_segment::{BoxRegion, box_region};
use crate::components::{Region, convex_hull};
use crate::ellipsoid_fit::{Outline, ShapePrior, fit_ellipsoid};
use crate::envelope::envelope_centre;
use crate::rectify::Rectification;
use crate::segment::{gap_closing_px, target_regions};
use crate::sphere_fit::{RadiusPrior, Start, fit_circle, fit_cylinder, fit_sphere};
use crate::target::{QualityFlag, Target3d};
use crate::zncc::{Gray, MatchParams, match_pixel};
use drivers::crop::Crop;
use image::RgbImage;
use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

/// A rectified stereo pair and the rectification that made it.
pub struct RectifiedPair<'a> {
    pub rectification: &'a Rectification,
    pub left: &'a RgbImage,
    pub right: &'a RgbImage,
}

/// Finds the targets of a crop in a rectified pair by itself (no detector) and returns them in the left
/// camera frame. The detection-driven methods of the papers are [`crate::locate::Localizer`]s.
pub trait SceneLocalizer: Send + Sync {
    fn name(&self) -> &'static str;
    fn localize(&self, pair: &RectifiedPair<'_>, crop: Crop) -> Vec<Target3d>;
}

/// Colour regions, ZNCC matching of the region's pixels along their rows (left-right checked),
/// triangulation, and a fit of the surface the crop shows ([`Surface`]); pieces of one target split by
/// a leaf are pooled first.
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
    /// Match every `step`-th pixel in x and y in regions of at least `dense_below_area` pixels,
    /// every pixel in smaller ones.
    pub step: usize,
    pub dense_below_area: usize,
    /// Pixels this close to the region edge are not matched: their window would straddle the
    /// target's silhouette, where the disparity jumps.
    pub edge_margin: u32,
    /// The same for a node ring. Matches near the band's edges fall behind it (their windows take in
    /// the stalk and the background), which bends the arc and shrinks the fitted cylinder, and its
    /// centre came out too near along the view. Margins of 2, 3 and 4 px gave mean errors of 1.00,
    /// 0.89 and 0.96 mm (sugarcane, seeds 101-120; 4 px leaves too few rows of a 10 px band), and
    /// dropping points within 3 px of the box's sides instead 0.97 mm. A radius prior from the silhouette width
    /// did worse than the free fit at any offset (1.58-3.31 mm, same seeds): the width's whole
    /// pixels are too coarse for a ring of 25-40 px.
    pub stalk_edge_margin: u32,
    /// Smallest target (all its pieces together), pixels, and fewest surface points for a fit.
    pub min_area: usize,
    pub min_points: usize,
    /// Disparity uncertainty of one match assumed for the covariance floor, pixels.
    pub sigma_disparity_px: f64,
    /// The same for a fruit's ellipsoid fit, whose silhouette fixes the shape that the depths alone
    /// leave open. With the fit's own covariance it is set, with the model error of
    /// [`crate::locate::region`], to put about 95 % of the errors within two sigma (tomato and
    /// camellia, seeds 1-40 and 101-120).
    pub fruit_sigma_disparity_px: f64,
    /// Quantile of implied centre depths for cluster envelopes ([`crate::envelope`]).
    pub envelope_quantile: f64,
}

impl Default for RegionStereo {
    fn default() -> Self {
        Self {
            min_depth: 0.2,
            max_depth: 1.5,
            matching: MatchParams::default(),
            step: 2,
            dense_below_area: 4000,
            edge_margin: 2,
            stalk_edge_margin: 3,
            min_area: 80,
            min_points: 30,
            sigma_disparity_px: 0.15,
            fruit_sigma_disparity_px: 0.03,
            envelope_quantile: 0.06,
        }
    }
}

/// The surface a crop's target shows the camera, which decides how its centre is fitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// A fruit: a sphere fit starts an ellipsoid fit, at any orientation, to the points and the
    /// silhouette ([`crate::ellipsoid_fit`]), which gives centre and mean radius. Fruit are not
    /// spheres, and a sphere through the cap the camera sees puts the centre off along the view by
    /// up to 4 mm.
    Sphere,
    /// A cluster of berries on a shell: too bumpy and too gappy for a sphere fit, so the envelope's
    /// circle comes from the outline and its depth from the front of the points
    /// ([`crate::envelope`]).
    ClusterEnvelope,
    /// A node ring on an upright stalk: a sphere through a thin band is ill-posed, so a cylinder is
    /// fitted with its axis along the image's vertical (the scan keeps the camera upright; stalks lean
    /// a few degrees at most).
    UprightStalk,
}

impl Surface {
    pub fn of(crop: Crop) -> Self {
        match crop {
            Crop::Tomato | Crop::Camellia => Surface::Sphere,
            Crop::Goji => Surface::ClusterEnvelope,
            Crop::Sugarcane => Surface::UprightStalk,
        }
    }
}

/// How far a fruit's semi-axes stray from each other ([`crate::ellipsoid_fit`]), chosen by
/// measurement on rows of both domains that no bench scores (region-fit, tomato, seeds 101-110,
/// `harvester bench localize --domain nominal|shifted`): relative sd 0.029, 0.06 and 0.1 gave mean
/// errors of 0.325, 0.334 and 0.350 mm on the nominal row and 2.83, 3.87 and 3.50 mm on the shifted
/// one; the points alone do not pin the depth semi-axis, so a weaker prior does worse even on
/// eccentric fruit. A 7x7 window matched at every second pixel shares most of itself with about
/// ten neighbours, hence ten points a sample (3 and 30 gave mean errors of 0.27 and 0.32 mm against
/// 0.28 mm, tomato seeds 101-120).
const FRUIT_SHAPE: ShapePrior = ShapePrior {
    relative_sd: 0.029,
    points_per_sample: 10.0,
};

/// Error of the outline's pixels, for the rays' miss distance (0.3 and 1.0 px gave mean errors of
/// 0.32 and 0.28 mm against 0.28 mm at 0.5 px, tomato seeds 101-120).
const OUTLINE_SIGMA_PX: f64 = 0.5;

/// Rays through the region's outline (its hull vertices, pixel centres), for a fit whose centre lies
/// at depth `z`, with [`OUTLINE_SIGMA_PX`]. The outline bounds the fruit's lateral semi-axes, which
/// with the cap's curvature fix the depth semi-axis; without it the fit fell short along the view
/// (tomato seeds 1-20: mean error 1.8 mm against 1.7 mm for a sphere). The hull's pixel centres
/// serve as the silhouette as they are: moved out by -0.25, 0 and +0.25 px they gave mean errors of
/// 0.48, 0.28 and 0.42 mm (tomato, seeds 101-120), so the colour threshold keeps edge pixels about
/// half covered.
fn outline_rays(rp: &RegionPoints, rect: &Rectification, z: f64) -> Option<Outline> {
    if rp.outline.len() < OUTLINE_MIN_VERTICES {
        return None;
    }
    let to_cam = rect.r1.inverse();
    let rays = rp
        .outline
        .iter()
        .map(|&(u, v)| {
            (to_cam * Vector3::new((u - rect.cx) / rect.f, (v - rect.cy) / rect.f, 1.0)).normalize()
        })
        .collect();
    Some(Outline {
        rays,
        sigma: OUTLINE_SIGMA_PX * z / rect.f,
    })
}

/// Regions down to this fraction of the minimum target area are matched as possible pieces.
const MIN_PIECE_FRACTION: usize = 4;

/// Fewest hull vertices for a circle fit to an outline.
const OUTLINE_MIN_VERTICES: usize = 6;
/// Correction of the outline circle's radius, pixels: the hull vertices sit on the berries that
/// stand out furthest, so the circle through them is larger than the envelope the depths imply.
/// Measured on goji rows (seeds 2, 4, 6, 11: mean errors 2.5, 2.3, 2.3, 2.7 mm at -1 px against
/// 2.9, 3.0, 3.0, 3.2 mm at +0.5 px), and checked on seeds 1-20.
const OUTLINE_RADIUS_OFFSET_PX: f64 = -1.0;

/// Pieces whose surfaces are closer than this many typical radii are one target.
const MERGE_TYPICAL_RADII: f64 = 1.6;

/// Largest disagreement of the left-to-right and right-to-left disparities of a kept match, pixels.
const LR_TOLERANCE_PX: f64 = 1.0;

/// How far the fine search reaches beyond the disparities of a region's coarse matches, pixels. A
/// tomato's cap spans about 13 px of disparity at 0.5 m where the 80 mm band spans 55, and every
/// fine match and its left-right check searched the whole band: narrowed, region-fit's time a
/// nominal tomato went from 18.1 to 11.4 ms on one core (tuning seeds 101-105). The coarse sample
/// (48 pixels spread over the region) reaches close to the surface's nearest and furthest parts;
/// 4 px on either side changed region-fit's figures on the tuning seeds 101-110 by (nominal tomato)
/// mean 0.325 -> 0.333 mm, p95 0.803 -> 0.791 mm, and on the other crops and the shifted row by
/// less than that or for the better.
const BAND_MARGIN_PX: i64 = 4;

/// Surface points of one region and what the fit needs to report.
struct RegionPoints {
    points: Vec<Point3<f64>>,
    matched_fraction: f64,
    bbox: [u32; 4],
    /// Mean pixel of the region (rectified left image), and its area.
    centroid: (f64, f64),
    area: usize,
    /// Convex hull of the region's pixels.
    outline: Vec<(f64, f64)>,
    at_border: bool,
}

impl RegionStereo {
    fn region_points(
        &self,
        region: &Region,
        inner: &(impl Fn(u32, u32) -> bool + Sync),
        left: &Gray,
        right: &Gray,
        rect: &Rectification,
    ) -> Option<RegionPoints> {
        let d_min = (rect.f * rect.baseline / self.max_depth).floor() as i64;
        let d_max = (rect.f * rect.baseline / self.min_depth).ceil() as i64;
        // Small regions (berries, node rings) are matched at every pixel, or too few points remain.
        let step = if region.area() < self.dense_below_area {
            1
        } else {
            self.step as u32
        };
        let candidates: Vec<(u32, u32)> = region
            .pixels
            .iter()
            .copied()
            .filter(|&(x, y)| x % step == 0 && y % step == 0 && inner(x, y))
            .collect();
        if candidates.is_empty() {
            return None;
        }
        // Coarse: a full-range search on a sparse subset; its median fixes the band for the rest,
        // and the coarse matches within that band narrow it to the disparities the region's surface
        // shows, less [`BAND_MARGIN_PX`] on either side.
        let stride = (candidates.len() / 48).max(1);
        let mut coarse: Vec<f64> = candidates
            .iter()
            .step_by(stride)
            .filter_map(|&(x, y)| {
                match_pixel(
                    left,
                    right,
                    x as usize,
                    y as usize,
                    d_min,
                    d_max,
                    &self.matching,
                )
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
        let inside: Vec<f64> = coarse
            .iter()
            .copied()
            .filter(|&d| (lo as f64..=hi as f64).contains(&d))
            .collect();
        let (lo, hi) = match (inside.first(), inside.last()) {
            (Some(&a), Some(&b)) => (
                (a.floor() as i64 - BAND_MARGIN_PX).max(lo),
                (b.ceil() as i64 + BAND_MARGIN_PX).min(hi),
            ),
            _ => (lo, hi),
        };
        let points: Vec<Point3<f64>> = candidates
            .iter()
            .filter_map(|&(x, y)| {
                let m = match_pixel(left, right, x as usize, y as usize, lo, hi, &self.matching)?;
                // Left-right consistency: the right pixel must match back to this one.
                let xr = (x as f64 - m.disparity).round();
                if xr < 0.0 {
                    return None;
                }
                let back = match_pixel(
                    right,
                    left,
                    xr as usize,
                    y as usize,
                    -hi,
                    -lo,
                    &self.matching,
                )?;
                ((m.disparity + back.disparity).abs() <= LR_TOLERANCE_PX)
                    .then(|| rect.triangulate(x as f64, y as f64, m.disparity))
            })
            .collect();
        Some(RegionPoints {
            matched_fraction: points.len() as f64 / candidates.len() as f64,
            points,
            bbox: region.bbox,
            centroid: region.centroid(),
            area: region.area(),
            outline: region.hull(),
            at_border: region.touches_border(rect.width, rect.height),
        })
    }

    fn fit(
        &self,
        rp: &RegionPoints,
        rect: &Rectification,
        surface: Surface,
        merged: bool,
    ) -> Option<Target3d> {
        let mut floor_px = self.sigma_disparity_px;
        let fit = match surface {
            Surface::Sphere => {
                let start = start_behind(rp, silhouette_radius(rp, rect, Silhouette::MeanSide)?)?;
                let sphere = fit_sphere(&rp.points, self.min_points, None, Some(start))?;
                let outline = outline_rays(rp, rect, sphere.centre.z);
                match fit_ellipsoid(
                    &rp.points,
                    outline.as_ref(),
                    &sphere,
                    self.min_points,
                    Some(FRUIT_SHAPE),
                ) {
                    Some(e) => {
                        floor_px = self.fruit_sigma_disparity_px;
                        e.into()
                    }
                    None => sphere,
                }
            }
            Surface::ClusterEnvelope => {
                // The envelope's image is a circle: the outline's hull vertices lie on it, also
                // where a leaf cuts it off (the cut is a chord, whose ends are on the circle).
                let ((u, v), r_px) = fit_circle(&rp.outline, OUTLINE_MIN_VERTICES)
                    .map(|(c, r)| (c, r + OUTLINE_RADIUS_OFFSET_PX))
                    .unwrap_or((rp.centroid, bbox_radius_px(rp.bbox, Silhouette::MeanSide)));
                let axis = rect.r1.inverse()
                    * Vector3::new((u - rect.cx) / rect.f, (v - rect.cy) / rect.f, 1.0);
                let radius = radius_at_depth(rp, rect, r_px)?;
                envelope_centre(
                    &rp.points,
                    &axis,
                    radius,
                    self.envelope_quantile,
                    self.min_points,
                )?
            }
            Surface::UprightStalk => {
                let axis = rect.r1.inverse() * Vector3::y();
                let silhouette = silhouette_radius(rp, rect, Silhouette::Width)?;
                let start = start_behind(rp, silhouette)?;
                let free = fit_cylinder(&rp.points, &axis, self.min_points, None, Some(start));
                match free {
                    Some(f) if (f.radius / silhouette - 1.0).abs() <= STALK_RADIUS_TOLERANCE => f,
                    _ => {
                        let prior = RadiusPrior {
                            radius: silhouette,
                            weight: STALK_PRIOR_WEIGHT * rp.points.len() as f64,
                        };
                        fit_cylinder(&rp.points, &axis, self.min_points, Some(prior), Some(start))?
                    }
                }
            }
        };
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
        let confidence =
            (kept * rp.matched_fraction.sqrt() * 0.9f64.powi(flags.len() as i32)).clamp(0.0, 1.0);
        Some(Target3d {
            centre: fit.centre,
            radius: fit.radius,
            covariance: fit.covariance + depth_floor(&fit.centre, rect, floor_px),
            confidence,
            method: "region-stereo",
            flags,
            points: fit.inliers.len(),
            bbox: rp.bbox,
        })
    }
}

/// sigma_Z = Z^2 / (f B) * sigma_d along the viewing direction, for `sigma_d` pixels of disparity
/// error (a floor for systematic matching error that averaging over many points does not remove).
fn depth_floor(c: &Point3<f64>, rect: &Rectification, sigma_d: f64) -> Matrix3<f64> {
    let sigma_z = c.z * c.z / (rect.f * rect.baseline) * sigma_d;
    let view = c.coords.normalize();
    view * view.transpose() * (sigma_z * sigma_z)
}

/// A front view of a node ring covers too little of the circle to always fix its radius: a free fit
/// whose radius is further than this (relative) from the silhouette's is redone held to the
/// silhouette radius with this weight, in points per surface point. The silhouette overestimates a
/// ring by a few pixels (blended edge pixels), so it only steps in when the free fit has failed.
const STALK_RADIUS_TOLERANCE: f64 = 0.3;
const STALK_PRIOR_WEIGHT: f64 = 10.0;

/// The component-wise median of a point set.
fn median_point(points: &[Point3<f64>]) -> Option<Point3<f64>> {
    if points.is_empty() {
        return None;
    }
    let med = |k: usize| {
        let mut v: Vec<f64> = points.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Some(Point3::new(med(0), med(1), med(2)))
}

/// The pieces of one target as one region: all points, the union of the boxes, the
/// area-weighted centroid.
fn pool(pieces: &[&RegionPoints]) -> RegionPoints {
    let n: f64 = pieces
        .iter()
        .map(|p| p.points.len() as f64)
        .sum::<f64>()
        .max(1.0);
    let mut all = RegionPoints {
        points: Vec::new(),
        matched_fraction: 0.0,
        bbox: pieces[0].bbox,
        centroid: (0.0, 0.0),
        area: 0,
        outline: Vec::new(),
        at_border: false,
    };
    for p in pieces {
        let w = p.points.len() as f64 / n;
        all.points.extend_from_slice(&p.points);
        all.matched_fraction += p.matched_fraction * w;
        all.area += p.area;
        all.outline.extend_from_slice(&p.outline);
        all.centroid.0 += p.centroid.0 * w;
        all.centroid.1 += p.centroid.1 * w;
        all.at_border |= p.at_border;
        all.bbox = [
            all.bbox[0].min(p.bbox[0]),
            all.bbox[1].min(p.bbox[1]),
            all.bbox[2].max(p.bbox[2]),
            all.bbox[3].max(p.bbox[3]),
        ];
    }
    all.outline = convex_hull(all.outline);
    all
}

/// A fit start behind the surface: the points' median pushed `radius` further along the view.
fn start_behind(rp: &RegionPoints, radius: f64) -> Option<Start> {
    let m = median_point(&rp.points)?.coords;
    Some(Start {
        centre: Point3::from(m + m.normalize() * radius),
        radius,
    })
}

/// Which extent of the region's box is the target's diameter.
#[derive(Clone, Copy, Debug)]
enum Silhouette {
    /// A round target: the mean of width and height.
    MeanSide,
    /// An upright stalk: the width.
    Width,
}

/// The radius the silhouette implies: half the box's extent, in pixels, at the depth of the centre
/// (the median surface depth plus that radius).
fn silhouette_radius(rp: &RegionPoints, rect: &Rectification, s: Silhouette) -> Option<f64> {
    radius_at_depth(rp, rect, bbox_radius_px(rp.bbox, s))
}

/// Half the box's extent, pixels.
fn bbox_radius_px([x0, y0, x1, y1]: [u32; 4], s: Silhouette) -> f64 {
    let (w, h) = ((x1 - x0 + 1) as f64, (y1 - y0 + 1) as f64);
    match s {
        Silhouette::MeanSide => (w + h) / 4.0,
        Silhouette::Width => w / 2.0,
    }
}

/// The metric radius of an image radius `r_px` at the depth of the centre: the median surface depth
/// plus that radius.
fn radius_at_depth(rp: &RegionPoints, rect: &Rectification, r_px: f64) -> Option<f64> {
    let mut z: Vec<f64> = rp.points.iter().map(|p| p.z).collect();
    if z.is_empty() || r_px >= rect.f {
        return None;
    }
    z.sort_by(f64::total_cmp);
    // R = r_px (Z + R) / f.
    Some(r_px * z[z.len() / 2] / (rect.f - r_px))
}

impl RegionStereo {
    /// Pixels this close to a region's edge are not matched ([`RegionStereo::edge_margin`]).
    fn margin(&self, surface: Surface) -> u32 {
        match surface {
            Surface::UprightStalk => self.stalk_edge_margin,
            _ => self.edge_margin,
        }
    }

    /// The region the box's own colour model ([`box_region`]) finds for a target of `crop` in
    /// `bbox` (x1, y1, x2, y2) of `image`: the one [`Self::localize_box`] matches, and the mask
    /// `harvester bench detect` scores against the renderer's.
    pub fn box_region(&self, image: &RgbImage, crop: Crop, bbox: [f64; 4]) -> Option<BoxRegion> {
        box_region(
            image,
            bbox,
            gap_closing_px(crop),
            self.min_area / MIN_PIECE_FRACTION,
        )
    }

    /// The target in one detection box (left image, pixels): its region from the box's own colour
    /// model ([`crate::box_segment`]), matched and fitted as a scene region is; `gray` is the pair
    /// in grey, made once for all the boxes of a frame.
    pub fn localize_box(
        &self,
        pair: &RectifiedPair<'_>,
        gray: (&Gray, &Gray),
        crop: Crop,
        bbox: [f64; 4],
    ) -> Option<Target3d> {
        let rect = pair.rectification;
        let surface = Surface::of(crop);
        let margin = self.margin(surface);
        let found = self.box_region(pair.left, crop, bbox)?;
        if found.region.area() < self.min_area {
            return None;
        }
        let inner = found.inner(margin);
        let rp = self.region_points(&found.region, &inner, gray.0, gray.1, rect)?;
        self.fit(&rp, rect, surface, found.pieces > 1)
    }
}

impl SceneLocalizer for RegionStereo {
    fn name(&self) -> &'static str {
        "region-stereo"
    }

    fn localize(&self, pair: &RectifiedPair<'_>, crop: Crop) -> Vec<Target3d> {
        let (left, right) = Gray::pair(pair.left, pair.right);
        self.localize_near(pair, (&left, &right), crop, None)
    }
}

impl RegionStereo {
    /// The targets of `crop` in the pair, from the colour regions whose box (x0, y0, x1, y1,
    /// inclusive, left image) `wanted` passes, or from every region with `None`; `gray` is the pair
    /// in grey. A caller that wants only some targets (those in a detector's boxes) saves the
    /// matching and fitting of the rest.
    pub fn localize_near(
        &self,
        pair: &RectifiedPair<'_>,
        (left, right): (&Gray, &Gray),
        crop: Crop,
        wanted: Option<&(dyn Fn([u32; 4]) -> bool + Sync)>,
    ) -> Vec<Target3d> {
        let rect = pair.rectification;
        let surface = Surface::of(crop);
        // Pieces far smaller than a target are kept until merging decides whether they belong to one.
        let seg = target_regions(pair.left, crop, self.min_area / MIN_PIECE_FRACTION);
        let margin = self.margin(surface);
        let eroded = seg.mask.erode(margin);
        let inner = |x, y| eroded.get(x, y);
        let parts: Vec<RegionPoints> = seg
            .regions
            .par_iter()
            .filter(|r| wanted.is_none_or(|w| w(r.bbox)))
            .filter_map(|r| self.region_points(r, &inner, left, right, rect))
            .collect();
        // One target seen as several regions (a leaf across it, berries apart): pieces whose
        // surfaces lie closer than their radii together, or than 1.6 times the typical radius of
        // the frame when a piece is too small to show its own, are pooled and fitted again.
        // Distinct targets stand further apart (the row keeps r1 + r2 + 20 mm between centres).
        let fits: Vec<Option<Target3d>> = parts
            .par_iter()
            .map(|p| self.fit(p, rect, surface, false))
            .collect();
        let mut radii: Vec<f64> = fits.iter().flatten().map(|t| t.radius).collect();
        radii.sort_by(f64::total_cmp);
        let typical = radii.get(radii.len() / 2).copied().unwrap_or(0.0);
        let anchors: Vec<Option<Point3<f64>>> =
            parts.iter().map(|p| median_point(&p.points)).collect();
        let mut group: Vec<usize> = (0..parts.len()).collect();
        fn root(g: &mut [usize], mut i: usize) -> usize {
            while g[i] != i {
                g[i] = g[g[i]];
                i = g[i];
            }
            i
        }
        for i in 0..parts.len() {
            for j in 0..i {
                let (Some(a), Some(b)) = (anchors[i], anchors[j]) else {
                    continue;
                };
                let own = match (&fits[i], &fits[j]) {
                    (Some(x), Some(y)) => x.radius + y.radius,
                    _ => 0.0,
                };
                if (a - b).norm() < own.max(MERGE_TYPICAL_RADII * typical) {
                    let (ri, rj) = (root(&mut group, i), root(&mut group, j));
                    group[ri] = rj;
                }
            }
        }
        let mut out = Vec::new();
        for r in 0..parts.len() {
            let members: Vec<usize> = (0..parts.len())
                .filter(|&i| root(&mut group, i) == r)
                .collect();
            let area: usize = members.iter().map(|&m| parts[m].area).sum();
            if area < self.min_area {
                continue;
            }
            match members[..] {
                [] => {}
                [only] => out.extend(fits[only].clone()),
                _ => {
                    let pooled = pool(&members.iter().map(|&m| &parts[m]).collect::<Vec<_>>());
                    let best = members
                        .iter()
                        .filter_map(|&m| fits[m].clone())
                        .max_by_key(|t| t.points);
                    out.extend(self.fit(&pooled, rect, surface, true).or(best));
                }
            }
        }
        out
    }
}
