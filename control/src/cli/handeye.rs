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

use crate::handeye_session::images::{BoardImages, FromImages, Skip};
use crate::handeye_session::{
    self, HandEyeSession, Input, Observations, RobotNoise, SessionError, Settings, points,
};
use anyhow::bail;
use handeye::transform_file;
use handeye::{Method, Mode};
use nalgebra::Isometry3;
use perception::calib::chessboard::Board;
use serde_json::{Value, json};
use std::path::PathBuf;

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

/// The input the options name, its values checked.
fn input(args: &HandeyeArgs) -> anyhow::Result<Input> {
    if let Some(path) = &args.stations {
        let stray = image_options(args, true);
        if !stray.is_empty() {
            bail!("{} go with --images, not --stations", stray.join(", "));
        }
        return Ok(Input::Stations(path.clone()));
    }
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
    Ok(Input::Images(BoardImages {
        dir: dir.clone(),
        poses: poses.clone(),
        calibration: calib.clone(),
        board,
        square_mm: square,
        max_pnp_rms_px: args.max_pnp_rms,
    }))
}

/// The go / no-go tolerance: `--tolerance-mm`, or the configuration's.
fn tolerance_mm(args: &HandeyeArgs) -> anyhow::Result<f64> {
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
    Ok(tolerance_mm)
}

/// Why an image was skipped, as the report says it.
fn skip_reason(skip: &Skip) -> String {
    match skip {
        Skip::View(e) => e.to_string(),
        Skip::Reprojection {
            rms_px,
            max_px,
            limit_px,
        } => format!(
            "board pose reprojects at {rms_px:.3} px RMS (max {max_px:.3} px, --max-pnp-rms {limit_px}): \
             a mis-detection or a wrong calibration"
        ),
    }
}

fn images_json(from: &FromImages) -> Value {
    from.images
        .iter()
        .map(|i| {
            json!({
                "image": i.name,
                "station": i.station,
                "pnp_rms_px": i.pnp_rms_px,
                "skipped": i.skipped.as_ref().map(skip_reason),
            })
        })
        .collect()
}

pub fn run_handeye(args: &HandeyeArgs) -> anyhow::Result<()> {
    let obs = Observations::read(&input(args)?)?;
    let tolerance_mm = tolerance_mm(args)?;
    if let Some(from) = &obs.images
        && !args.json
    {
        for i in &from.images {
            match (&i.skipped, i.pnp_rms_px) {
                (Some(why), _) => println!("{}: skipped: {}", i.name, skip_reason(why)),
                (None, Some(rms)) => println!(
                    "{}: station {}, board pose RMS {rms:.3} px",
                    i.name,
                    i.station.unwrap_or_default()
                ),
                (None, None) => {}
            }
        }
    }
    let settings = Settings {
        mode: args.mode,
        method: args.method,
        robot_noise: RobotNoise {
            translation_mm: args.robot_noise_mm,
            rotation_deg: args.robot_noise_deg,
        },
        tolerance_mm,
    };
    let session = match handeye_session::calibrate(&obs, &settings) {
        Ok(session) => session,
        Err(e) => {
            if let (true, SessionError::Solve { error, .. }) = (args.json, &e) {
                let mut j = json!({
                    "method": args.method.name(),
                    "mode": mode_name(args.mode),
                    "stations": obs.stations.len(),
                    "X": Value::Null,
                    "rejected_stations": [],
                    "per_station": [],
                    "point_error_95_mm": Value::Null,
                    "degenerate": error.to_string(),
                });
                if let Some(from) = &obs.images {
                    j["images"] = images_json(from);
                }
                println!("{}", serde_json::to_string_pretty(&j)?);
            }
            return Err(e.into());
        }
    };
    if let Some(out) = &args.out {
        session.write_transform(out)?;
        eprintln!("wrote {}", out.display());
    }
    print_session(args, &obs, &session, tolerance_mm)
}

/// The report of a calibration: one JSON object, or the text table.
fn print_session(
    args: &HandeyeArgs,
    obs: &Observations,
    session: &HandEyeSession,
    tolerance_mm: f64,
) -> anyhow::Result<()> {
    let cal = &session.calibration;
    let rms_px = &session.rms_px;
    // The image each station came from, when it came from one.
    let image_of = |k: usize| -> Option<&str> { obs.images.as_ref().and_then(|f| f.image_of(k)) };
    let to = args.mode.result_frame();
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
            if let Some(px) = rms_px {
                j["rms_px"] = json!(px[i]);
                j["image"] = json!(image_of(i));
            }
            j
        })
        .collect();
    let e95 = session.point_error_95_mm;
    if args.json {
        let mut j = json!({
            "method": args.method.name(),
            "start": cal.start.map(|m| m.name()),
            "mode": mode_name(args.mode),
            "stations": obs.stations.len(),
            "from": "camera",
            "to": to,
            "X": transform_file::pose_value(&cal.estimate.x),
            "target": transform_file::pose_value(&cal.estimate.w),
            "rejected_stations": cal.rejected,
            "per_station": per_station,
            "point_error_95_mm": e95,
            "tolerance_mm": tolerance_mm,
            "go": session.go,
            "degenerate": false,
        });
        if let Some(from) = &obs.images {
            j["images"] = images_json(from);
            j["skipped_images"] = json!(from.skipped());
            j["refined_on_pixels"] = json!(session.refined_on_pixels);
        }
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let start = cal
        .start
        .map(|m| format!(" (started from {})", m.name()))
        .unwrap_or_default();
    let refined = if session.refined_on_pixels {
        ", refined on the reprojection error"
    } else {
        ""
    };
    println!(
        "{} stations, {}, method {}{start}{refined}",
        obs.stations.len(),
        mode_name(args.mode),
        args.method.name()
    );
    print_transform(&format!("X (camera -> {to})"), &cal.estimate.x);
    match rms_px {
        Some(_) => println!("station  rotation_deg  translation_mm  rms_px  image"),
        None => println!("station  rotation_deg  translation_mm"),
    }
    for (i, r) in cal.per_station.iter().enumerate() {
        let mark = if cal.rejected.contains(&i) {
            "  rejected"
        } else {
            ""
        };
        let px = match rms_px {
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
    match (e95, session.go) {
        (Some(e), Some(go)) => println!(
            "95 % error of a point 0.5 m in front of the camera, in the base frame: {e:.3} mm -> {} (tolerance {} mm)",
            if go { "GO" } else { "NO-GO" },
            tolerance_mm
        ),
        _ => println!("95 % point error: only method nls has an error model"),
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

pub fn run_points(args: &PointsArgs) -> anyhow::Result<()> {
    let fit = points::register(&args.pairs)?;
    let (pairs, reg, tre) = (&fit.pairs, &fit.registration, &fit.tre);
    if let Some(out) = &args.out {
        transform_file::write(out, &fit.camera_to_base, "points")?;
        eprintln!("wrote {}", out.display());
    }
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
            "transform": transform_file::to_value(&fit.camera_to_base, None),
            "per_point": per_point,
            "fre_rms_mm": reg.fre_rms() * 1e3,
            "predicted_tre_mm": {
                "centre": tre.centre_mm,
                "edges": tre.edges_mm,
                "corners": tre.corners_mm,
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
        "predicted target registration error (RMS): centre of the touched volume {:.3} mm, its corners up to {:.3} mm",
        tre.centre_mm, tre.edges_mm
    );
    Ok(())
}
