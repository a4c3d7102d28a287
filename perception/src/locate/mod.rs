//! The localisation seam of the reference papers' pipelines: detections in, camera-frame targets out.
//!
//! A [`Localizer`] takes a rectified pair (with its rectification: P1, P2, Q, f, B) and the detector's
//! boxes in the rectified left image (optionally instance masks, and the right image's boxes where the
//! method pairs boxes), and returns one result a detection: the target's centre in the (unrectified)
//! left camera frame, its radius, a covariance propagated from the match's disparity uncertainty
//! ([`uncertainty`]), the method and quality flags. The methods:
//!
//! - [`census::CensusMatch`] (`census`, paper 001, tomato);
//! - [`lbp_ncc::LbpNcc`] (`lbp-ncc`, paper 004, Camellia);
//! - [`dense::DenseDepth`] (`dense`, paper 002, goji: SGBM, or a learned stereo model
//!   ([`cloud::DenseSource`]), and a robust depth at the target);
//! - [`sphere::SphereCloud`] (`sphere-fit`, paper 003, tomato: point cloud, voxels, LOF, sphere fit);
//! - [`region::RegionFit`] (`region-fit`, ours: region stereo and a surface fit, gated by the boxes).
//!
//! Box-centre methods measure the front surface of the target on the ray through the box centre; the
//! target's centre lies one radius further along that ray ([`surface_to_centre`]).

pub mod boxes;
pub mod census;
pub mod cloud;
pub mod dense;
pub mod depth_gate;
pub mod lbp_ncc;
pub mod otsu;
pub mod region;
pub mod sift;
pub mod sphere;
pub mod uncertainty;

use crate::localize::RectifiedPair;
use crate::localize::Surface;
use crate::target::Target3d;
pub use boxes::{BoxPx, Detection, Detections, pair_boxes};
use drivers::crop::Crop;
use nalgebra::{Point3, Vector3};

/// Why a detection gave no target.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LocateError {
    #[error("no box in the right image pairs with it (epipolar band and order)")]
    NoRightBox,
    #[error("no match: {0}")]
    NoMatch(String),
    #[error("the box leaves the image or is too small to match")]
    BadBox,
    #[error(
        "depth {z:.3} m is outside the {lo:.3}-{hi:.3} m that the box's size and the camera allow \
         (a false match)"
    )]
    ImplausibleDepth { z: f64, lo: f64, hi: f64 },
}

/// A localisation method of the seam.
pub trait Localizer: Send + Sync {
    /// The method's name, as the CLI takes it.
    fn name(&self) -> &'static str;
    /// One result a left detection, in order.
    fn locate(
        &self,
        pair: &RectifiedPair<'_>,
        dets: &Detections<'_>,
    ) -> Vec<Result<Target3d, LocateError>>;
}

/// The method names the CLI accepts, in the order the benchmark reports them.
pub const METHODS: [&str; 6] = [
    "sift-homography",
    "census",
    "lbp-ncc",
    "dense",
    "sphere-fit",
    "region-fit",
];

/// A method by its CLI name.
pub fn method(name: &str) -> Option<Box<dyn Localizer>> {
    method_with(name, &cloud::DenseSource::Sgbm)
}

/// A method by its CLI name, `dense` and `sphere-fit` on the disparity map of `source`, behind the
/// depth gate ([`depth_gate`]) as every method is.
pub fn method_with(name: &str, source: &cloud::DenseSource) -> Option<Box<dyn Localizer>> {
    use depth_gate::DepthGate;
    match name {
        "sift-homography" => Some(Box::new(DepthGate(sift::SiftHomography::default()))),
        "census" => Some(Box::new(DepthGate(census::CensusMatch::default()))),
        "lbp-ncc" => Some(Box::new(DepthGate(lbp_ncc::LbpNcc::default()))),
        "region-fit" => Some(Box::new(DepthGate(region::RegionFit::default()))),
        "dense" => Some(Box::new(DepthGate(dense::DenseDepth {
            source: source.clone(),
            ..Default::default()
        }))),
        "sphere-fit" => Some(Box::new(DepthGate(sphere::SphereCloud {
            source: source.clone(),
            ..Default::default()
        }))),
        _ => None,
    }
}

/// A target's radius from its box and the depth of its front surface.
///
/// A sphere of radius r whose centre is at depth Zc spans f r / Zc pixels of half-width; with the
/// front surface at Zs = Zc - r on the central ray, r = r_px Zs / (f - r_px). For a fruit or a cluster
/// the box's mean half extent stands for r_px; an upright stalk's box is as wide as the stalk and only
/// as high as the node ring, so its half width does.
pub fn radius_from_box(b: &BoxPx, surface_depth: f64, f: f64, crop: Crop) -> f64 {
    let r_px = match Surface::of(crop) {
        Surface::UprightStalk => 0.5 * b.width(),
        Surface::Sphere | Surface::ClusterEnvelope => 0.25 * (b.width() + b.height()),
    };
    (r_px * surface_depth / (f - r_px).max(1.0)).max(0.0)
}

/// Image-position uncertainty of a box centre as the target's centre, pixels: a detector's box (and
/// a box cut short by a leaf) sits a few per cent of its size off the target's true outline; 3 % of
/// the mean side was measured on the virtual row (`harvester bench localize`).
pub fn box_centre_sigma_px(b: &BoxPx) -> f64 {
    0.03 * 0.5 * (b.width() + b.height()) + 0.5
}

/// Uncertainty of a box-derived radius, metres: the same few per cent of the size, plus a pixel.
pub fn box_radius_sigma(radius: f64, depth: f64, f: f64) -> f64 {
    0.05 * radius + depth / f
}

/// The target of the box-centre methods (census, lbp-ncc, sift-homography): the front surface on the
/// box centre's ray at disparity `d`, its centre one box-derived radius further, and the covariance of
/// the box centre's position, the disparity (`sigma_d`, pixels) and the radius. Confidence 1, one
/// point and no flags, for the caller to set.
pub fn box_centre_target(
    rect: &crate::Rectification,
    b: &BoxPx,
    class: Crop,
    d: f64,
    sigma_d: f64,
    method: &'static str,
) -> Target3d {
    let (bcx, bcy) = b.centre();
    let z = rect.depth(d);
    let surface = rect.triangulate(bcx, bcy, d);
    let radius = radius_from_box(b, z, rect.f, class);
    let cov = uncertainty::point_covariance(rect, bcx, bcy, d, box_centre_sigma_px(b), sigma_d);
    Target3d {
        centre: surface_to_centre(&surface, radius),
        radius,
        covariance: uncertainty::add_along(
            &cov,
            &surface.coords,
            box_radius_sigma(radius, z, rect.f),
        ),
        confidence: 1.0,
        method,
        flags: Vec::new(),
        points: 1,
        bbox: [b.x1 as u32, b.y1 as u32, b.x2 as u32, b.y2 as u32],
    }
}

/// The centre of a target whose front surface point on a viewing ray is `surface`: one radius further
/// along the same ray.
pub fn surface_to_centre(surface: &Point3<f64>, radius: f64) -> Point3<f64> {
    let ray: Vector3<f64> = surface.coords.normalize();
    surface + ray * radius
}
