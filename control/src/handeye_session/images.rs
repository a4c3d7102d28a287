//! The stations of a hand-eye calibration from board images: the images of a folder (png, jpg),
//! sorted by name, pair up in order with the rows of a robot poses CSV (the `g2b_*` columns of
//! [`super::table::read_stations`]); each is searched for the board
//! ([`perception::calib::chessboard`]) and its target -> camera pose computed from the corners and the
//! calibration file's left camera ([`perception::calib::pnp`]). An image without the board, or whose
//! pose reprojects worse than the RMS limit, is reported by name and skipped with its pose row.

use super::table::{Table, TableError};
use drivers::camera::Intrinsics;
use drivers::camera::files::FileError;
use handeye::Station;
use handeye::reprojection::{Corner, Noise};
use perception::calib::chessboard::Board;
use perception::calib::{CalibError, board_points, pnp};
use std::path::{Path, PathBuf};

/// Where the board images are and what they show.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardImages {
    /// The folder of images (png, jpg, jpeg) from the calibration's left camera.
    pub dir: PathBuf,
    /// The robot poses CSV, one row an image in name order.
    pub poses: PathBuf,
    /// The camera calibration file (any format [`drivers::camera::files::load`] reads).
    pub calibration: PathBuf,
    /// Inner corners of the board.
    pub board: Board,
    /// Side of a square, millimetres.
    pub square_mm: f64,
    /// An image whose board pose reprojects its corners worse than this RMS is skipped, pixels.
    pub max_pnp_rms_px: f64,
}

/// Why the board images could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ImagesError {
    #[error("{}: cannot read folder: {reason}", dir.display())]
    Folder {
        dir: PathBuf,
        reason: std::io::Error,
    },
    #[error(
        "{}: {images} images (png, jpg), but {} has {rows} pose rows: they pair up in name order",
        dir.display(),
        poses.display()
    )]
    Count {
        dir: PathBuf,
        images: usize,
        poses: PathBuf,
        rows: usize,
    },
    #[error(
        "{}: {width}x{height} pixels, but the left camera of {} is {camera_width}x{camera_height}",
        file.display(),
        calibration.display()
    )]
    Size {
        file: PathBuf,
        width: u32,
        height: u32,
        calibration: PathBuf,
        camera_width: u32,
        camera_height: u32,
    },
    #[error(transparent)]
    Table(#[from] TableError),
    #[error(transparent)]
    Calibration(#[from] FileError),
    #[error(transparent)]
    Image(#[from] CalibError),
}

/// What one image gave.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageOutcome {
    /// The file name.
    pub name: String,
    /// The station it became, or `None` when it was skipped.
    pub station: Option<usize>,
    /// The RMS reprojection error of its board pose, when one was computed, pixels.
    pub pnp_rms_px: Option<f64>,
    /// Why it was skipped.
    pub skipped: Option<Skip>,
}

/// Why an image gave no station.
#[derive(Clone, Debug, PartialEq)]
pub enum Skip {
    /// No board in it, or no pose from its corners.
    View(pnp::ViewError),
    /// Its board pose reprojects its corners worse than [`BoardImages::max_pnp_rms_px`]: a
    /// mis-detection or a wrong calibration.
    Reprojection {
        rms_px: f64,
        /// The largest error of one corner, pixels.
        max_px: f64,
        limit_px: f64,
    },
}

/// The image side of a calibration from board images: what each image gave, and the corners of
/// each station.
#[derive(Clone, Debug)]
pub struct FromImages {
    /// One entry an image, in name order.
    pub images: Vec<ImageOutcome>,
    /// Station `k`'s corners (board points in metres, pixels).
    pub corners: Vec<Vec<Corner>>,
    /// The camera the corners were seen with.
    pub camera: Intrinsics,
}

impl FromImages {
    /// The name of the image station `k` came from.
    pub fn image_of(&self, k: usize) -> Option<&str> {
        self.images
            .iter()
            .find(|i| i.station == Some(k))
            .map(|i| i.name.as_str())
    }

    /// The names of the images skipped, in name order.
    pub fn skipped(&self) -> Vec<String> {
        self.images
            .iter()
            .filter(|i| i.skipped.is_some())
            .map(|i| i.name.clone())
            .collect()
    }

    /// The corner noise an axis from the board poses' fits of the stations
    /// ([`Noise::pixel_from_pose_fits`]), pixels.
    pub fn pixel_noise(&self) -> f64 {
        Noise::pixel_from_pose_fits(
            self.images
                .iter()
                .filter_map(|i| Some((i.pnp_rms_px?, self.corners[i.station?].len()))),
        )
    }
}

/// The board images of `dir` (png, jpg, jpeg), sorted by file name.
fn image_files(dir: &Path) -> Result<Vec<PathBuf>, ImagesError> {
    let folder = |reason| ImagesError::Folder {
        dir: dir.to_path_buf(),
        reason,
    };
    let mut files = Vec::new();
    for e in std::fs::read_dir(dir).map_err(folder)? {
        let path = e.map_err(folder)?.path();
        let ext = path
            .extension()
            .and_then(|x| x.to_str())
            .map(|x| x.to_ascii_lowercase());
        if path.is_file() && matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            files.push(path);
        }
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    Ok(files)
}

/// Detects the board in every image, computes its pose, and pairs the good ones with their robot
/// poses into stations. Unreadable files, a count of images other than of pose rows, and an image of
/// another size than the camera's are errors; a board not found or badly placed skips its image.
pub fn stations_from_images(
    input: &BoardImages,
) -> Result<(Vec<Station>, FromImages), ImagesError> {
    let files = image_files(&input.dir)?;
    let table = Table::read(&input.poses)?;
    if files.len() != table.len() {
        return Err(ImagesError::Count {
            dir: input.dir.clone(),
            images: files.len(),
            poses: input.poses.clone(),
            rows: table.len(),
        });
    }
    let camera = drivers::camera::files::load(&input.calibration, None)?.left;
    let points = board_points(input.board, input.square_mm * 1e-3);
    let (mut stations, mut corners, mut images) = (Vec::new(), Vec::new(), Vec::new());
    for (row, file) in files.iter().enumerate() {
        let gripper_to_base = table.pose(row, "g2b")?;
        let name = file
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let img = perception::calib::load_gray(file)?;
        if img.dimensions() != (camera.width, camera.height) {
            return Err(ImagesError::Size {
                file: file.clone(),
                width: img.width(),
                height: img.height(),
                calibration: input.calibration.clone(),
                camera_width: camera.width,
                camera_height: camera.height,
            });
        }
        let mut outcome = ImageOutcome {
            name,
            station: None,
            pnp_rms_px: None,
            skipped: None,
        };
        match pnp::view(&img, input.board, &points, &camera) {
            Err(e) => outcome.skipped = Some(Skip::View(e)),
            Ok(v) if v.pose.rms > input.max_pnp_rms_px => {
                outcome.pnp_rms_px = Some(v.pose.rms);
                outcome.skipped = Some(Skip::Reprojection {
                    rms_px: v.pose.rms,
                    max_px: v.pose.max,
                    limit_px: input.max_pnp_rms_px,
                });
            }
            Ok(v) => {
                outcome.pnp_rms_px = Some(v.pose.rms);
                outcome.station = Some(stations.len());
                stations.push(Station {
                    gripper_to_base,
                    target_to_camera: v.pose.pose,
                });
                corners.push(
                    points
                        .iter()
                        .zip(&v.corners)
                        .map(|(b, q)| Corner {
                            board: *b,
                            pixel: *q,
                        })
                        .collect(),
                );
            }
        }
        images.push(outcome);
    }
    Ok((
        stations,
        FromImages {
            images,
            corners,
            camera,
        },
    ))
}
