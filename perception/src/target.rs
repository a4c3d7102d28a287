//! A localised target: where it is in the camera frame, how sure we are, and what went wrong.

use nalgebra::{Matrix3, Point3};
use serde::Serialize;

/// Something a consumer of a measurement should know about it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QualityFlag {
    /// Fewer surface points than the fit asks for; the centre is less certain.
    FewPoints,
    /// Many matches were rejected (occlusion, highlights, low texture).
    ManyOutliers,
    /// The region touches the image border, so part of the target may be outside the view.
    AtImageBorder,
    /// Several regions were merged into one target (a leaf split its silhouette).
    Merged,
    /// The box centre lay on a leaf or branch; the match point was moved onto the target.
    OccludedCentreMoved,
    /// The match's minimum or peak was not unique (ties, or a peak at the end of the search).
    AmbiguousMatch,
    /// No right-image box was given; it was inferred from the left box by correlation.
    RightBoxInferred,
}

/// A target in the left camera's optical frame (x right, y down, z forward), metres.
#[derive(Clone, Debug, Serialize)]
pub struct Target3d {
    pub centre: Point3<f64>,
    /// Radius of the fitted surface (fruit, cluster envelope, stalk), metres.
    pub radius: f64,
    /// Covariance of `centre`, m^2.
    #[serde(skip)]
    pub covariance: Matrix3<f64>,
    /// 0..1: share of matched points that the fit kept, discounted for the flags.
    pub confidence: f64,
    pub method: &'static str,
    pub flags: Vec<QualityFlag>,
    /// Surface points used for the fit.
    pub points: usize,
    /// Bounding box in the rectified left image: x0, y0, x1, y1 (pixels, inclusive).
    pub bbox: [u32; 4],
}
