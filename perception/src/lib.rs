//! From stereo pixels to targets in the camera frame.
//!
//! The first localisation path ([`localize::RegionStereo`]) closes the harvest loop: rectify the pair
//! ([`rectify`]), segment the targets by colour ([`segment`]), match every target pixel along its
//! rectified row with zero-mean normalised cross-correlation and sub-pixel refinement ([`zncc`]),
//! triangulate ([`rectify::Rectification::triangulate`]), and fit the surface the crop shows: an
//! ellipsoid to a fruit's points and outline ([`ellipsoid_fit`], started from a sphere,
//! [`sphere_fit`]), the envelope of a berry cluster ([`envelope`]), a cylinder to a stalk's node ring.
//! The detector's boxes pick the targets wanted (`region-fit`), and where the colour rule does not
//! tell a box's target from its surroundings, a colour model of the box's own finds its region
//! ([`box_segment`]); the reference papers' pipelines come
//! behind the same detection seam [`locate::Localizer`].
//!
//! Perception never talks to hardware: it takes images and calibrations from `drivers` and returns
//! points in the (left, unrectified) camera frame, for `handeye` to convert.

pub mod box_segment;
pub mod calib;
pub mod components;
pub mod detect;
pub mod ellipsoid_fit;
pub mod envelope;
pub mod localize;
pub mod locate;
pub mod rectify;
pub mod segment;
pub mod sgbm;
pub mod sphere_fit;
pub mod stereo_model;
pub mod target;
pub mod zncc;

pub use localize::{RegionStereo, SceneLocalizer};
pub use rectify::Rectification;
pub use target::{QualityFlag, Target3d};
