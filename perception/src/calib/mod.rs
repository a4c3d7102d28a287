//! Camera calibration from chessboard images: detection ([`chessboard`], [`subpix`]), Zhang's
//! single-camera calibration ([`homography`], [`zhang`], solved with [`lm`]) and the stereo rig
//! ([`stereo`]).
//!
//! Conventions are OpenCV's throughout: pixel centres at integer coordinates, the 5-term
//! distortion `k1 k2 p1 p2 k3` of [`drivers::camera::Distortion`], board poses as Rodrigues vectors,
//! and a stereo `(R, T)` that maps left-camera coordinates into the right camera's.
//!
//! The detector is our own (about 400 lines) rather than the `calib-targets` / `chess-corners`
//! crates: those are young (0.x, several breaking releases a year), bring a CLI and their own image
//! pyramid by default, and do not order corners as OpenCV does, which every file and tool downstream
//! expects. On OpenCV's sample stereo set (13 pairs, 9x6) ours finds every board, orders the corners
//! as `findChessboardCorners`, and with OpenCV's fixed refinement window (the `stereo_calib`
//! sample's 11 px half window) gives OpenCV's intrinsics and baseline to 0.01 %. By default the
//! window is also capped at half the corner spacing, so that it never reaches the next corner on
//! small or oblique boards; on the sample set that lowers the stereo RMS (0.421 px against OpenCV's
//! 0.447 px) and moves the right camera's focal lengths by 0.3 %.

pub mod chessboard;
pub mod homography;
pub mod lm;
pub mod pnp;
pub mod session;
pub mod stereo;
pub mod subpix;
pub mod zhang;

use std::path::{Path, PathBuf};

/// Calibration could not run: which input, and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error("{}: cannot read image: {message}", path.display())]
    Image { path: PathBuf, message: String },
    #[error("{}: chessboard not found: {reason}", path.display())]
    NotFound {
        path: PathBuf,
        reason: chessboard::NotFound,
    },
    #[error("{found} usable views, at least {needed} needed{detail}")]
    TooFewViews {
        found: usize,
        needed: usize,
        /// What was left out and why (empty, or starting with "; ").
        detail: String,
    },
    #[error("{0}")]
    Degenerate(String),
}

/// Reads an image file as grey levels.
pub fn load_gray(path: &Path) -> Result<image::GrayImage, CalibError> {
    image::open(path)
        .map(|i| i.to_luma8())
        .map_err(|e| CalibError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}

/// The board's corners in its own frame (`z = 0`), row by row as [`chessboard::find_corners`] orders
/// the image corners; `square` is the side of a square in the caller's length unit.
pub fn board_points(board: chessboard::Board, square: f64) -> Vec<nalgebra::Point3<f64>> {
    (0..board.rows)
        .flat_map(|r| {
            (0..board.cols)
                .map(move |c| nalgebra::Point3::new(c as f64 * square, r as f64 * square, 0.0))
        })
        .collect()
}
