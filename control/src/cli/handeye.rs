//! `harvester calibrate handeye` and `harvester calibrate points`: the hand-eye transform from robot
//! stations ([`handeye::calibrate`]) or from probe-touched point pairs ([`handeye::registration`]).
//!
//! `handeye --stations FILE.csv` reads one station a row: `g2b_r00 .. g2b_r22 g2b_tx g2b_ty g2b_tz`
//! (gripper -> base, rotation row-major, metres) and `t2c_r00 .. t2c_tz` (target -> camera); other
//! columns are ignored. It prints the method, `X` (camera -> gripper, or camera -> base for
//! eye-to-hand), the rejected stations, per-station residuals, the 95 % error of a point 0.5 m in front
//! of the camera after conversion to the base frame and go / no-go against `--tolerance-mm`; a degenerate
//! station set is refused with the motion that would fix it (`"degenerate"` in `--json`).
//!
//! `handeye --images DIR --poses POSES.csv --calib CAMERA_FILE --board COLSxROWS --square MM` is the
//! same solve from the board images themselves: the images of `DIR` (png, jpg), sorted by name, pair
//! up in order with the rows of `POSES.csv` (the `g2b_*` columns above); each is searched for the
//! board ([`perception::calib::chessboard`]) and its target -> camera pose computed from the corners
//! and the calibration file's left camera ([`perception::calib::pnp`]). An image without the board,
//! or whose pose reprojects worse than `--max-pnp-rms`, is reported by name and skipped with its pose
//! row. With `nls`, `X` and the target pose are then refined on the reprojection error of every
//! corner ([`handeye::reprojection`]; the robot poses may move by their noise, `--robot-noise-mm`
//! and `--robot-noise-deg`, the corner noise comes from the board poses' fits), and each station
//! reports its RMS in pixels with the measured robot poses (`rms_px`; the
//! classic methods report theirs without the refinement). The 95 % point error stays the pose-space
//! refinement's, whose error model also absorbs robot-pose noise, which the pixel model takes as zero.
//!
//! `points --pairs FILE.csv` reads `cam_x cam_y cam_z base_x base_y base_z` (metres) and, when present,
//! `cam_sx cam_sy cam_sz` (1-sigma of the camera point along the camera axes, metres) to weight the
//! fit; it prints the camera -> base transform, per-point residuals and the predicted target
//! registration error at the centre of the touched volume and at its corners.
//!
//! `--out FILE` writes the transform file of [`handeye::transform_file`] (`{"from", "to", "method",
//! "R", "t"}`, metres), which `harvester probe-touch report --transform` reads.

use anyhow::{Context, bail};
use handeye::degeneracy::Limits;
use handeye::nls::Options;
use handeye::registration::{self, Pair};
use handeye::reprojection::{self, Corner};
use handeye::transform_file;
use handeye::{Base, Calibration, Camera, Flange, Method, Mode, Problem, Station, Transform};
use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use perception::calib::chessboard::{self, Board};
use perception::calib::{board_points, pnp, zhang};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["stations", "images"])))]
pub struct HandeyeArgs {
    /// Stations CSV: g2b_r00..g2b_r22, g2b_tx..g2b_tz, t2c_r00..t2c_r22, t2c_tx..t2c_tz (metres).
    #[arg(long)]
    pub stations: Option<PathBuf>,
    /// Folder of board images (png, jpg) from the calibration's left camera, sorted by name, one a
    /// row of --poses.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Robot poses CSV, one row an image: g2b_r00..g2b_r22, g2b_tx..g2b_tz (gripper -> base, metres).
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Camera calibration file (OpenCV YAML, ROS, TOML or ZED conf at HD); its left camera is used.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Inner corners of the board, COLSxROWS (OpenCV's patternSize), e.g. 9x6.
    #[arg(long)]
    pub board: Option<Board>,
    /// Side of a square, millimetres.
    #[arg(long)]
    pub square: Option<f64>,
    /// Skip an image whose board pose reprojects its corners worse than this RMS, pixels.
    #[arg(long, default_value_t = 1.0)]
    pub max_pnp_rms: f64,
    /// Robot pose translation noise (1-sigma an axis), millimetres: the prior of the pixel refinement.
    #[arg(long, default_value_t = 0.05)]
    pub robot_noise_mm: f64,
    /// Robot pose rotation noise (1-sigma an axis), degrees.
    #[arg(long, default_value_t = 0.005)]
    pub robot_noise_deg: f64,
    /// eye-in-hand (camera on the flange) or eye-to-hand (camera fixed in the cell).
    #[arg(long, default_value = "eye-in-hand", value_parser = parse_mode)]
    pub mode: Mode,
    /// nls, tsai, park, horaud, andreff, daniilidis, shah or li.
    #[arg(long, default_value = "nls", value_parser = parse_method)]
    pub method: Method,
    /// Go when the 95 % error of a point 0.5 m in front of the camera is within this, millimetres;
    /// default: `camera.hand_eye_tolerance_mm` of the configuration.
    #[arg(long)]
    pub tolerance_mm: Option<f64>,
    /// Configuration file (TOML) with the go / no-go tolerance; default: the embedded default.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write the transform (JSON) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct PointsArgs {
    /// Pairs CSV: cam_x, cam_y, cam_z, base_x, base_y, base_z (metres); optional cam_sx, cam_sy, cam_sz.
    #[arg(long)]
    pub pairs: PathBuf,
    /// Write the transform (JSON) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    s.parse()
}

fn parse_method(s: &str) -> Result<Method, String> {
    s.parse()
}

/// A CSV file with a header row, read by column name.
pub(crate) struct Table {
    path: PathBuf,
    header: Vec<String>,
    /// `(line number, fields)` of every non-empty data row.
    rows: Vec<(usize, Vec<String>)>,
}

impl Table {
    pub(crate) fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, head)) = lines.next() else {
            bail!("{}: empty file (expected a header row)", path.display());
        };
        let split =
            |l: &str| -> Vec<String> { l.split(',').map(|f| f.trim().to_string()).collect() };
        let header = split(head);
        let mut rows = Vec::new();
        for (k, l) in lines {
            let fields = split(l);
            if fields.len() != header.len() {
                bail!(
                    "{}: line {}: {} fields, but the header has {} columns",
                    path.display(),
                    k + 1,
                    fields.len(),
                    header.len()
                );
            }
            rows.push((k + 1, fields));
        }
        Ok(Self {
            path: path.to_path_buf(),
            header,
            rows,
        })
    }

    pub(crate) fn len(&self) -> usize {
        self.rows.len()
    }

    pub(crate) fn has(&self, col: &str) -> bool {
        self.header.iter().any(|h| h == col)
    }

    fn column(&self, col: &str) -> anyhow::Result<usize> {
        self.header
            .iter()
            .position(|h| h == col)
            .with_context(|| format!("{}: missing column {col}", self.path.display()))
    }

    /// The finite number in row `row` (0-based data row), column `col`.
    pub(crate) fn value(&self, row: usize, col: &str) -> anyhow::Result<f64> {
        let c = self.column(col)?;
        let (line, fields) = &self.rows[row];
        let text = &fields[c];
        let v: f64 = text.parse().map_err(|_| {
            anyhow::anyhow!(
                "{}: line {line} (row {row}), column {col}: {text:?} is not a number",
                self.path.display()
            )
        })?;
        if !v.is_finite() {
            bail!(
                "{}: line {line} (row {row}), column {col}: {text} is not finite",
                self.path.display()
            );
        }
        Ok(v)
    }

    /// A vector from three columns.
    pub(crate) fn vector(&self, row: usize, cols: [&str; 3]) -> anyhow::Result<Vector3<f64>> {
        Ok(Vector3::new(
            self.value(row, cols[0])?,
            self.value(row, cols[1])?,
            self.value(row, cols[2])?,
        ))
    }

    /// The pose `prefix_r00 .. prefix_r22, prefix_tx .. prefix_tz` of a row; the rotation must be
    /// orthonormal with determinant +1 to 1e-6.
    fn pose(&self, row: usize, prefix: &str) -> anyhow::Result<Isometry3<f64>> {
        let mut r = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                r[(i, j)] = self.value(row, &format!("{prefix}_r{i}{j}"))?;
            }
        }
        let off = (r.transpose() * r - Matrix3::identity()).abs().max();
        let det = r.determinant();
        if off > 1e-6 || (det - 1.0).abs() > 1e-6 {
            bail!(
                "{}: line {} (row {row}), columns {prefix}_r00..{prefix}_r22: not a rotation \
                 (max |R^T R - I| = {off:.2e}, det = {det:.6}); give the rotation row-major and orthonormal",
                self.path.display(),
                self.rows[row].0
            );
        }
        let t = self.vector(
            row,
            [
                &format!("{prefix}_tx"),
                &format!("{prefix}_ty"),
                &format!("{prefix}_tz"),
            ]
            .map(|s| s.as_str()),
        )?;
        Ok(pose(&r, &t))
    }
}

fn pose(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r)),
    )
}

/// Reads the stations of a CSV file.
pub fn read_stations(path: &Path) -> anyhow::Result<Vec<Station>> {
    let table = Table::read(path)?;
    (0..table.len())
        .map(|row| {
            Ok(Station {
                gripper_to_base: table.pose(row, "g2b")?,
                target_to_camera: table.pose(row, "t2c")?,
            })
        })
        .collect()
}

/// The image side of a run from board images: what each image gave, and the corners of each station.
struct FromImages {
    /// One entry an image, in name order.
    images: Vec<ImageOutcome>,
    /// Station `k`'s corners (board points in metres, pixels).
    corners: Vec<Vec<Corner>>,
    /// The camera the corners were seen with.
    camera: drivers::camera::Intrinsics,
}

/// What one image gave.
struct ImageOutcome {
    name: String,
    /// The station it became, or `None` when it was skipped.
    station: Option<usize>,
    pnp_rms_px: Option<f64>,
    /// Why it was skipped.
    skipped: Option<String>,
}

/// The board images of `dir` (png, jpg, jpeg), sorted by file name.
fn image_files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("{}: cannot read folder", dir.display()))?;
    let mut files = Vec::new();
    for e in entries {
        let path = e
            .with_context(|| format!("{}: cannot read folder", dir.display()))?
            .path();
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

/// The options that go with `--images`, those given (`given`) or those missing.
fn image_options(args: &HandeyeArgs, given: bool) -> Vec<&'static str> {
    [
        ("--poses", args.poses.is_some()),
        ("--calib", args.calib.is_some()),
        ("--board", args.board.is_some()),
        ("--square", args.square.is_some()),
    ]
    .into_iter()
    .filter(|(_, g)| *g == given)
    .map(|(name, _)| name)
    .collect()
}

/// Detects the board in every image, computes its pose, and pairs the good ones with their robot
/// poses into stations.
fn stations_from_images(args: &HandeyeArgs) -> anyhow::Result<(Vec<Station>, FromImages)> {
    let (Some(dir), Some(poses), Some(calib), Some(board), Some(square)) = (
        &args.images,
        &args.poses,
        &args.calib,
        args.board,
        args.square,
    ) else {
        bail!(
            "--images needs --poses, --calib, --board and --square; missing: {}",
            image_options(args, false).join(", ")
        );
    };
    if !(square.is_finite() && square > 0.0) {
        bail!("--square {square}: expected a positive side length in millimetres");
    }
    for (name, v) in [
        ("--robot-noise-mm", args.robot_noise_mm),
        ("--robot-noise-deg", args.robot_noise_deg),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} {v}: expected a positive number");
        }
    }
    if !(args.max_pnp_rms.is_finite() && args.max_pnp_rms > 0.0) {
        bail!(
            "--max-pnp-rms {}: expected a positive number of pixels",
            args.max_pnp_rms
        );
    }
    let files = image_files(dir)?;
    let table = Table::read(poses)?;
    if files.len() != table.len() {
        bail!(
            "{}: {} images (png, jpg), but {} has {} pose rows: they pair up in name order",
            dir.display(),
            files.len(),
            poses.display(),
            table.len()
        );
    }
    let camera = drivers::camera::files::load(calib, None)?.left;
    let points = board_points(board, square * 1e-3);
    let (mut stations, mut corners, mut images) = (Vec::new(), Vec::new(), Vec::new());
    for (row, file) in files.iter().enumerate() {
        let gripper_to_base = table.pose(row, "g2b")?;
        let name = file
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let img = perception::calib::load_gray(file)?;
        if img.dimensions() != (camera.width, camera.height) {
            bail!(
                "{}: {}x{} pixels, but the left camera of {} is {}x{}",
                file.display(),
                img.width(),
                img.height(),
                calib.display(),
                camera.width,
                camera.height
            );
        }
        let mut outcome = ImageOutcome {
            name,
            station: None,
            pnp_rms_px: None,
            skipped: None,
        };
        match chessboard::find_corners(&img, board) {
            Err(e) => outcome.skipped = Some(format!("board not found: {e}")),
            Ok(found) => match pnp::solve(&camera, &points, &found) {
                Err(e) => outcome.skipped = Some(format!("no board pose: {e}")),
                Ok(p) if p.rms > args.max_pnp_rms => {
                    outcome.pnp_rms_px = Some(p.rms);
                    outcome.skipped = Some(format!(
                        "board pose reprojects at {:.3} px RMS (max {:.3} px, --max-pnp-rms {}): \
                         a mis-detection or a wrong calibration",
                        p.rms, p.max, args.max_pnp_rms
                    ));
                }
                Ok(p) => {
                    outcome.pnp_rms_px = Some(p.rms);
                    outcome.station = Some(stations.len());
                    stations.push(Station {
                        gripper_to_base,
                        target_to_camera: p.pose,
                    });
                    corners.push(
                        points
                            .iter()
                            .zip(&found)
                            .map(|(b, q)| Corner {
                                board: *b,
                                pixel: *q,
                            })
                            .collect(),
                    );
                }
            },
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

/// With corners: for `nls`, `X` and `W` refined on the reprojection error; for every method, the RMS
/// in pixels of each station.
fn pixels(
    cal: &mut Calibration,
    stations: &[Station],
    from: &FromImages,
    robot_noise: (f64, f64),
) -> anyhow::Result<Vec<f64>> {
    let problem = Problem::new(cal.mode, stations);
    let cam = from.camera;
    let project =
        move |p: &Point3<f64>| -> Point2<f64> { zhang::project(&cam, &Isometry3::identity(), p) };
    if cal.method != Method::Nls {
        return Ok(reprojection::station_rms(
            &problem,
            &from.corners,
            &project,
            &cal.estimate,
        ));
    }
    // The corner noise an axis from the board poses' fits: their squared errors over their degrees of
    // freedom (2 a corner, less the 6 of the pose).
    let (ss, dof) = from
        .images
        .iter()
        .filter_map(|i| Some((i.station?, i.pnp_rms_px?)))
        .fold((0.0, 0.0), |(ss, dof), (k, rms)| {
            let n = from.corners[k].len() as f64;
            (ss + rms * rms * n, dof + 2.0 * n - 6.0)
        });
    let noise = reprojection::Noise {
        pixel: (ss / dof).sqrt().max(1e-3),
        robot_rotation: robot_noise.0.to_radians(),
        robot_translation: robot_noise.1 * 1e-3,
    };
    let r = reprojection::refine(
        &problem,
        &from.corners,
        &project,
        &cal.estimate,
        &cal.rejected,
        &noise,
    )
    .map_err(|e| anyhow::anyhow!("refinement on the reprojection error: {e}"))?;
    cal.estimate = r.estimate;
    cal.per_station = handeye::quality::residuals(&problem, &r.estimate);
    Ok(r.rms_px)
}

fn images_json(from: &FromImages) -> Value {
    from.images
        .iter()
        .map(|i| {
            json!({
                "image": i.name,
                "station": i.station,
                "pnp_rms_px": i.pnp_rms_px,
                "skipped": i.skipped,
            })
        })
        .collect()
}

pub fn run_handeye(args: &HandeyeArgs) -> anyhow::Result<()> {
    let (stations, from_images, source) = match &args.stations {
        Some(path) => {
            let stray = image_options(args, true);
            if !stray.is_empty() {
                bail!("{} go with --images, not --stations", stray.join(", "));
            }
            (read_stations(path)?, None, path.clone())
        }
        None => {
            let (st, from) = stations_from_images(args)?;
            let dir = args.images.clone().unwrap_or_default();
            (st, Some(from), dir)
        }
    };
    let tolerance_mm = match args.tolerance_mm {
        Some(t) => t,
        None => {
            let cfg = match &args.config {
                Some(path) => crate::config::Config::load(path)?,
                None => crate::config::Config::embedded(),
            };
            cfg.validate()?;
            cfg.camera.hand_eye_tolerance_mm
        }
    };
    if !(tolerance_mm.is_finite() && tolerance_mm > 0.0) {
        bail!("--tolerance-mm {tolerance_mm}: expected a positive number");
    }
    if let Some(from) = &from_images
        && !args.json
    {
        for i in &from.images {
            match (&i.skipped, i.pnp_rms_px) {
                (Some(why), _) => println!("{}: skipped: {why}", i.name),
                (None, Some(rms)) => println!(
                    "{}: station {}, board pose RMS {rms:.3} px",
                    i.name,
                    i.station.unwrap_or_default()
                ),
                (None, None) => {}
            }
        }
    }
    let result = handeye::calibrate(
        &stations,
        args.mode,
        args.method,
        &Limits::default(),
        &Options::default(),
    );
    let mut cal = match result {
        Ok(c) => c,
        Err(e) => {
            if args.json {
                let mut j = json!({
                    "method": args.method.name(),
                    "mode": mode_name(args.mode),
                    "stations": stations.len(),
                    "X": Value::Null,
                    "rejected_stations": [],
                    "per_station": [],
                    "point_error_95_mm": Value::Null,
                    "degenerate": e.to_string(),
                });
                if let Some(from) = &from_images {
                    j["images"] = images_json(from);
                }
                println!("{}", serde_json::to_string_pretty(&j)?);
            }
            bail!("{}: {e}", source.display());
        }
    };
    let rms_px = match &from_images {
        Some(from) => Some(pixels(
            &mut cal,
            &stations,
            from,
            (args.robot_noise_deg, args.robot_noise_mm),
        )?),
        None => None,
    };
    // The image each station came from, when it came from one.
    let image_of = |k: usize| -> Option<&str> {
        from_images.as_ref().and_then(|f| {
            f.images
                .iter()
                .find(|i| i.station == Some(k))
                .map(|i| i.name.as_str())
        })
    };
    let to = args.mode.result_frame();
    if let Some(out) = &args.out {
        let method = args.method.name();
        match args.mode {
            Mode::EyeInHand => transform_file::write(
                out,
                &Transform::<Camera, Flange>::from_isometry(cal.estimate.x),
                method,
            )?,
            Mode::EyeToHand => transform_file::write(
                out,
                &Transform::<Camera, Base>::from_isometry(cal.estimate.x),
                method,
            )?,
        }
        eprintln!("wrote {}", out.display());
    }
    let per_station: Vec<Value> = cal
        .per_station
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut j = json!({
                "station": i,
                "rotation_deg": r.rotation_deg(),
                "translation_mm": r.translation_mm(),
                "rejected": cal.rejected.contains(&i),
            });
            if let Some(px) = &rms_px {
                j["rms_px"] = json!(px[i]);
                j["image"] = json!(image_of(i));
            }
            j
        })
        .collect();
    let e95 = cal.point_error_95.map(|e| e * 1e3);
    let go = e95.map(|_| cal.go(tolerance_mm * 1e-3));
    let refined_on_pixels = rms_px.is_some() && args.method == Method::Nls;
    if args.json {
        let mut j = json!({
            "method": args.method.name(),
            "start": cal.start.map(|m| m.name()),
            "mode": mode_name(args.mode),
            "stations": stations.len(),
            "from": "camera",
            "to": to,
            "X": transform_file::pose_value(&cal.estimate.x),
            "target": transform_file::pose_value(&cal.estimate.w),
            "rejected_stations": cal.rejected,
            "per_station": per_station,
            "point_error_95_mm": e95,
            "tolerance_mm": tolerance_mm,
            "go": go,
            "degenerate": false,
        });
        if let Some(from) = &from_images {
            j["images"] = images_json(from);
            j["skipped_images"] = from
                .images
                .iter()
                .filter(|i| i.skipped.is_some())
                .map(|i| i.name.clone())
                .collect();
            j["refined_on_pixels"] = json!(refined_on_pixels);
        }
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let start = cal
        .start
        .map(|m| format!(" (started from {})", m.name()))
        .unwrap_or_default();
    let refined = if refined_on_pixels {
        ", refined on the reprojection error"
    } else {
        ""
    };
    println!(
        "{} stations, {}, method {}{start}{refined}",
        stations.len(),
        mode_name(args.mode),
        args.method.name()
    );
    print_transform(&format!("X (camera -> {to})"), &cal.estimate.x);
    match &rms_px {
        Some(_) => println!("station  rotation_deg  translation_mm  rms_px  image"),
        None => println!("station  rotation_deg  translation_mm"),
    }
    for (i, r) in cal.per_station.iter().enumerate() {
        let mark = if cal.rejected.contains(&i) {
            "  rejected"
        } else {
            ""
        };
        let px = match &rms_px {
            Some(px) => format!("  {:>6.3}  {}", px[i], image_of(i).unwrap_or("")),
            None => String::new(),
        };
        println!(
            "{i:>7}  {:>12.4}  {:>14.3}{px}{mark}",
            r.rotation_deg(),
            r.translation_mm()
        );
    }
    if cal.rejected.is_empty() {
        println!("rejected stations: none");
    } else {
        println!("rejected stations: {:?}", cal.rejected);
    }
    match e95 {
        Some(e) => println!(
            "95 % error of a point 0.5 m in front of the camera, in the base frame: {e:.3} mm -> {} (tolerance {} mm)",
            if e <= tolerance_mm { "GO" } else { "NO-GO" },
            tolerance_mm
        ),
        None => println!("95 % point error: only method nls has an error model"),
    }
    Ok(())
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::EyeInHand => "eye-in-hand",
        Mode::EyeToHand => "eye-to-hand",
    }
}

fn print_transform(label: &str, t: &Isometry3<f64>) {
    println!("{label}:");
    let r = t.rotation.to_rotation_matrix().into_inner();
    let v = t.translation.vector * 1e3;
    for i in 0..3 {
        println!(
            "  [{:>10.6} {:>10.6} {:>10.6}]   t{} = {:>10.3} mm",
            r[(i, 0)],
            r[(i, 1)],
            r[(i, 2)],
            ["x", "y", "z"][i],
            v[i]
        );
    }
}

/// Reads point pairs, with per-point covariances when `cam_sx, cam_sy, cam_sz` are all present.
pub(crate) fn read_pairs(path: &Path) -> anyhow::Result<Vec<Pair>> {
    let table = Table::read(path)?;
    let weighted = ["cam_sx", "cam_sy", "cam_sz"].iter().all(|c| table.has(c));
    (0..table.len())
        .map(|row| {
            let camera_cov = if weighted {
                let s = table.vector(row, ["cam_sx", "cam_sy", "cam_sz"])?;
                if s.iter().any(|v| *v <= 0.0) {
                    bail!(
                        "{}: row {row}, columns cam_sx..cam_sz: sigmas must be positive",
                        path.display()
                    );
                }
                Some(Matrix3::from_diagonal(&s.component_mul(&s)))
            } else {
                None
            };
            Ok(Pair {
                camera: table.vector(row, ["cam_x", "cam_y", "cam_z"])?,
                base: table.vector(row, ["base_x", "base_y", "base_z"])?,
                camera_cov,
            })
        })
        .collect()
}

pub fn run_points(args: &PointsArgs) -> anyhow::Result<()> {
    let pairs = read_pairs(&args.pairs)?;
    let reg = registration::register(&pairs)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.pairs.display()))?;
    let camera_to_base = Transform::<Camera, Base>::from_isometry(reg.transform);
    if let Some(out) = &args.out {
        transform_file::write(out, &camera_to_base, "points")?;
        eprintln!("wrote {}", out.display());
    }
    // The touched volume: the bounding box of the camera points; its centre and its 8 corners.
    let lo = pairs
        .iter()
        .fold(Vector3::repeat(f64::INFINITY), |a, p| a.inf(&p.camera));
    let hi = pairs
        .iter()
        .fold(Vector3::repeat(f64::NEG_INFINITY), |a, p| a.sup(&p.camera));
    let centre = (lo + hi) / 2.0;
    let corners: Vec<Vector3<f64>> = (0..8)
        .map(|k| {
            Vector3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            )
        })
        .collect();
    let tre_centre = reg.predicted_tre(&centre) * 1e3;
    let tre_corners: Vec<f64> = corners.iter().map(|c| reg.predicted_tre(c) * 1e3).collect();
    let tre_edges = tre_corners.iter().cloned().fold(0.0, f64::max);
    let per_point: Vec<Value> = reg
        .residuals
        .iter()
        .enumerate()
        .map(|(i, r)| json!({"index": i, "residual_mm": [r.x * 1e3, r.y * 1e3, r.z * 1e3], "error_mm": r.norm() * 1e3}))
        .collect();
    if args.json {
        let j = json!({
            "pairs": pairs.len(),
            "weighted": reg.weighted,
            "transform": transform_file::to_value(&camera_to_base, None),
            "per_point": per_point,
            "fre_rms_mm": reg.fre_rms() * 1e3,
            "predicted_tre_mm": {
                "centre": tre_centre,
                "edges": tre_edges,
                "corners": tre_corners,
            },
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!(
        "{} pairs, {}",
        pairs.len(),
        if reg.weighted {
            "weighted by the camera-point covariances"
        } else {
            "unweighted (Kabsch)"
        }
    );
    print_transform("camera -> base", &reg.transform);
    println!("point  residual_x_mm  residual_y_mm  residual_z_mm  error_mm");
    for (i, r) in reg.residuals.iter().enumerate() {
        let r = r * 1e3;
        println!(
            "{i:>5}  {:>13.3}  {:>13.3}  {:>13.3}  {:>8.3}",
            r.x,
            r.y,
            r.z,
            r.norm()
        );
    }
    println!("fit residual (FRE) RMS {:.3} mm", reg.fre_rms() * 1e3);
    println!(
        "predicted target registration error (RMS): centre of the touched volume {tre_centre:.3} mm, its corners up to {tre_edges:.3} mm"
    );
    Ok(())
}
