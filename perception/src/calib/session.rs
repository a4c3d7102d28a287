//! From image files to a stereo calibration: detection in every pair (in parallel), a report of the
//! pairs where the board was not found, then [`super::stereo::calibrate`].

use super::chessboard::{self, Board};
use super::stereo::{self, StereoResult};
use super::{CalibError, board_points, load_gray};
use nalgebra::Point2;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// A pair left out, and why.
#[derive(Clone, Debug)]
pub struct Rejected {
    pub left: PathBuf,
    pub right: PathBuf,
    pub reason: String,
}

/// A stereo calibration and the pairs it used.
#[derive(Clone, Debug)]
pub struct StereoSession {
    pub result: StereoResult,
    pub used: Vec<(PathBuf, PathBuf)>,
    pub rejected: Vec<Rejected>,
    /// Indices into `used` of the pairs whose RMS is over three times the median: worth a look
    /// (blur, a corner taken on the wrong square), though they were kept.
    pub outliers: Vec<usize>,
}

type Detection = Result<(Vec<Point2<f64>>, (u32, u32)), CalibError>;

fn detect(path: &Path, board: Board) -> Detection {
    let img = load_gray(path)?;
    chessboard::find_corners(&img, board)
        .map(|c| (c, img.dimensions()))
        .map_err(|reason| CalibError::NotFound {
            path: path.to_path_buf(),
            reason,
        })
}

/// Calibrates from `left[i]`/`right[i]` pairs of `board` images, squares of side `square`.
/// Unreadable images are errors; pairs without a board in both images are reported in
/// [`StereoSession::rejected`]; fewer than 3 usable pairs is [`CalibError::TooFewViews`].
pub fn calibrate_stereo(
    left: &[PathBuf],
    right: &[PathBuf],
    board: Board,
    square: f64,
) -> Result<StereoSession, CalibError> {
    calibrate_stereo_with_progress(left, right, board, square, &|_| {})
}

/// What [`calibrate_stereo_with_progress`] reports as it goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// One more pair searched for the board (called from the detection threads, in any order).
    PairDetected,
    /// Detection is over; the calibration itself (a few seconds) starts.
    Calibrating,
}

/// [`calibrate_stereo`], telling `progress` about each pair detected and when the optimisation
/// starts (for a progress bar; detection takes most of the time).
pub fn calibrate_stereo_with_progress(
    left: &[PathBuf],
    right: &[PathBuf],
    board: Board,
    square: f64,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<StereoSession, CalibError> {
    if left.len() != right.len() {
        return Err(CalibError::Degenerate(format!(
            "{} left images but {} right images: they must pair up",
            left.len(),
            right.len()
        )));
    }
    let found: Vec<(Detection, Detection)> = left
        .par_iter()
        .zip(right)
        .map(|(l, r)| {
            let found = (detect(l, board), detect(r, board));
            progress(Progress::PairDetected);
            found
        })
        .collect();
    let (mut lv, mut rv, mut used, mut rejected) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut sizes: Option<((u32, u32), (u32, u32))> = None;
    for ((l, r), (dl, dr)) in left.iter().zip(right).zip(found) {
        match (dl, dr) {
            (Ok((cl, sl)), Ok((cr, sr))) => {
                if let Some((a, b)) = sizes
                    && (a, b) != (sl, sr)
                {
                    return Err(CalibError::Degenerate(format!(
                        "{} / {}: image size {}x{} / {}x{} differs from the first pair's {}x{} / {}x{}",
                        l.display(),
                        r.display(),
                        sl.0,
                        sl.1,
                        sr.0,
                        sr.1,
                        a.0,
                        a.1,
                        b.0,
                        b.1
                    )));
                }
                sizes = Some((sl, sr));
                lv.push(cl);
                rv.push(cr);
                used.push((l.clone(), r.clone()));
            }
            (dl, dr) => {
                let mut reasons = Vec::new();
                for d in [dl, dr] {
                    match d {
                        Err(e @ CalibError::NotFound { .. }) => reasons.push(e.to_string()),
                        Err(e) => return Err(e),
                        Ok(_) => {}
                    }
                }
                rejected.push(Rejected {
                    left: l.clone(),
                    right: r.clone(),
                    reason: reasons.join("; "),
                });
            }
        }
    }
    let Some((sl, sr)) = sizes.filter(|_| lv.len() >= 3) else {
        let detail: String = rejected
            .iter()
            .map(|x| {
                format!(
                    "; left out {} / {}: {}",
                    x.left.display(),
                    x.right.display(),
                    x.reason
                )
            })
            .collect();
        return Err(CalibError::TooFewViews {
            found: lv.len(),
            needed: 3,
            detail,
        });
    };
    progress(Progress::Calibrating);
    let result =
        stereo::calibrate(&board_points(board, square), &lv, &rv, sl, sr).map_err(|e| match e {
            CalibError::Degenerate(why) => CalibError::Degenerate(format!(
                "{why} (the {} pairs from {} / {} to {} / {})",
                used.len(),
                used[0].0.display(),
                used[0].1.display(),
                used[used.len() - 1].0.display(),
                used[used.len() - 1].1.display()
            )),
            e => e,
        })?;
    let mut sorted = result.per_view_rms.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let outliers = (0..sorted.len())
        .filter(|&i| result.per_view_rms[i] > 3.0 * median)
        .collect();
    Ok(StereoSession {
        result,
        used,
        rejected,
        outliers,
    })
}
