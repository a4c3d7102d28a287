//! `harvester calibrate`: the stereo calibration files users bring, read and rectified.
//!
//! `calibrate show FILE` reads any supported file ([`drivers::camera::files`]: OpenCV FileStorage
//! YAML, ROS `camera_info` pair, the harvester's TOML, a ZED `SN<serial>.conf` at the chosen
//! resolution) and prints the Bouguet rectification as OpenCV's `stereoRectify` gives it
//! ([`perception::Rectification`]): P1, P2, Q, the baseline and the valid ROIs. `--out` writes the
//! calibration again in another format (a ZED conf to OpenCV YAML, ROS or TOML).
//!
//! `calibrate stereo --left GLOB --right GLOB --board COLSxROWS --square MM` calibrates the rig from
//! chessboard pairs ([`perception::calib::session`]: detection, Zhang per camera, then `(R, T)` with
//! the intrinsics fixed, as OpenCV's `stereoCalibrate` with `CALIB_FIX_INTRINSIC`), prints the
//! per-view and overall RMS, both cameras and the rig, and with `--out` writes the calibration. The
//! globs match file names (`*`, `?`) in one folder; the sorted matches pair up in order. In `--json`,
//! lengths are metres, as in the files. On a terminal, a progress bar on stderr follows the board
//! detection (silent under `--json` and when stderr is not a terminal).

use anyhow::{Context, bail};
use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format, ZedResolution};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use perception::Rectification;
use perception::calib::chessboard::Board;
use perception::calib::session::{self, Progress};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    pub command: CalibrateCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum CalibrateCmd {
    /// Read a calibration file and print its rectification (P1, P2, Q, baseline, ROI).
    Show(ShowArgs),
    /// Calibrate a stereo rig from chessboard image pairs.
    Stereo(StereoArgs),
    /// Hand-eye transform from robot stations (gripper -> base, target -> camera poses).
    Handeye(crate::cli::handeye::HandeyeArgs),
    /// Camera -> base transform from probe-touched point pairs.
    Points(crate::cli::handeye::PointsArgs),
}

#[derive(clap::Args, Debug)]
pub struct StereoArgs {
    /// Left images, e.g. 'data/left*.jpg' (quote it so the shell leaves it alone).
    #[arg(long)]
    pub left: String,
    /// Right images; the sorted matches of both globs pair up in order.
    #[arg(long)]
    pub right: String,
    /// Inner corners of the board, COLSxROWS (OpenCV's patternSize), e.g. 9x6.
    #[arg(long)]
    pub board: Board,
    /// Side of a square, millimetres.
    #[arg(long)]
    pub square: f64,
    /// Write the calibration to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Format of --out: yaml (OpenCV), ros or toml.
    #[arg(long, default_value = "yaml")]
    pub format: OutFormat,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct ShowArgs {
    /// OpenCV YAML, ROS camera_info (the *left*.yaml of the pair), TOML or ZED SN<serial>.conf.
    pub file: PathBuf,
    /// Resolution of a ZED conf: 2K, FHD, HD or VGA.
    #[arg(long, default_value = "HD")]
    pub resolution: ZedResolution,
    /// Free scaling, 0 (valid pixels only) to 1 (all pixels); default: OpenCV's -1, no scaling.
    #[arg(long, allow_negative_numbers = true)]
    pub alpha: Option<f64>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write the calibration to this file too.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Format of --out: yaml (OpenCV), ros or toml.
    #[arg(long, default_value = "yaml")]
    pub format: OutFormat,
}

/// The formats the harvester writes.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum OutFormat {
    Yaml,
    Ros,
    Toml,
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    match args.command {
        CalibrateCmd::Show(a) => show(&a),
        CalibrateCmd::Stereo(a) => stereo(&a),
        CalibrateCmd::Handeye(a) => crate::cli::handeye::run_handeye(&a),
        CalibrateCmd::Points(a) => crate::cli::handeye::run_points(&a),
    }
}

/// Writes `cal` in `format`; ROS also needs the rectification. Returns the files written.
pub fn write(
    path: &Path,
    cal: &StereoCalibration,
    rect: &Rectification,
    format: OutFormat,
) -> anyhow::Result<Vec<PathBuf>> {
    Ok(match format {
        OutFormat::Yaml => files::save(path, cal, Format::OpencvYaml)?,
        OutFormat::Toml => files::save(path, cal, Format::Toml)?,
        OutFormat::Ros => files::ros::write_pair(
            path,
            cal,
            [rect.r1.matrix(), rect.r2.matrix()],
            [&rect.p1, &rect.p2],
        )?,
    })
}

fn rows<R: nalgebra::Dim, C: nalgebra::Dim, S: nalgebra::RawStorage<f64, R, C>>(
    m: &nalgebra::Matrix<f64, R, C, S>,
) -> Vec<Vec<f64>> {
    m.row_iter().map(|r| r.iter().copied().collect()).collect()
}

fn show(args: &ShowArgs) -> anyhow::Result<()> {
    if let Some(a) = args.alpha
        && !(a == -1.0 || (0.0..=1.0).contains(&a))
    {
        bail!("--alpha {a}: expected -1 or a value from 0 to 1");
    }
    let cal = files::load(&args.file, Some(args.resolution))?;
    let alpha = args.alpha.filter(|a| *a >= 0.0);
    let rect = Rectification::with_alpha(&cal, alpha);
    if let Some(out) = &args.out {
        for path in write(out, &cal, &rect, args.format)
            .with_context(|| format!("writing {}", out.display()))?
        {
            eprintln!("wrote {}", path.display());
        }
    }
    if args.json {
        let j = serde_json::json!({
            "file": args.file.display().to_string(),
            "id": cal.id,
            "width": rect.width,
            "height": rect.height,
            "alpha": args.alpha.unwrap_or(-1.0),
            "R1": rows(rect.r1.matrix()),
            "R2": rows(rect.r2.matrix()),
            "P1": rows(&rect.p1),
            "P2": rows(&rect.p2),
            "Q": rows(&rect.q),
            "baseline": rect.baseline,
            "roi_left": rect.roi_left,
            "roi_right": rect.roi_right,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!(
        "{} ({}, {}x{})",
        args.file.display(),
        cal.id,
        rect.width,
        rect.height
    );
    for (name, cam) in [("left", &cal.left), ("right", &cal.right)] {
        let d = cam.distortion;
        println!(
            "{name:>5}: fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist [{:.6}, {:.6}, {:.6}, {:.6}, {:.6}]",
            cam.fx, cam.fy, cam.cx, cam.cy, d.k1, d.k2, d.p1, d.p2, d.k3
        );
    }
    let t = cal.translation * 1e3;
    println!("T [{:.4}, {:.4}, {:.4}] mm", t.x, t.y, t.z);
    for (name, m) in [
        ("R1", rows(rect.r1.matrix())),
        ("R2", rows(rect.r2.matrix())),
        ("P1", rows(&rect.p1)),
        ("P2", rows(&rect.p2)),
        ("Q", rows(&rect.q)),
    ] {
        for (i, row) in m.iter().enumerate() {
            let cells: Vec<String> = row.iter().map(|v| format!("{v:14.6}")).collect();
            println!("{:>2} {}", if i == 0 { name } else { "" }, cells.join(" "));
        }
    }
    println!("baseline {:.4} mm", rect.baseline * 1e3);
    for (name, r) in [("left", rect.roi_left), ("right", rect.roi_right)] {
        println!(
            "ROI {name}: x {} y {} w {} h {}",
            r.x, r.y, r.width, r.height
        );
    }
    Ok(())
}

/// A bar over the pairs searched for the board, on stderr, drawn only when stderr is a terminal
/// and the output is not `--json` (so pipes, logs and JSON consumers see nothing of it).
fn progress_bar(pairs: usize, json: bool) -> ProgressBar {
    if json || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(pairs as u64), ProgressDrawTarget::stderr());
    if let Ok(style) =
        ProgressStyle::with_template("{spinner} detecting boards {bar:30} {pos}/{len} pairs {msg}")
    {
        bar.set_style(style);
    }
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    bar
}

/// `*` and `?` matching of a whole file name.
fn name_matches(pattern: &[u8], name: &[u8]) -> bool {
    match (pattern.split_first(), name.split_first()) {
        (None, None) => true,
        (Some((b'*', rest)), _) => {
            name_matches(rest, name) || (!name.is_empty() && name_matches(pattern, &name[1..]))
        }
        (Some((b'?', rest)), Some((_, n))) => name_matches(rest, n),
        (Some((p, rest)), Some((c, n))) if p == c => name_matches(rest, n),
        _ => false,
    }
}

/// The sorted files matching `pattern` (wildcards in the file name only).
fn glob(pattern: &str) -> anyhow::Result<Vec<PathBuf>> {
    let path = Path::new(pattern);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        bail!("{pattern}: expected a file-name pattern such as left*.jpg");
    };
    if dir.to_str().is_some_and(|d| d.contains(['*', '?'])) {
        bail!("{pattern}: wildcards are supported in the file name only");
    }
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{pattern}: cannot read folder {}", dir.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| name_matches(name.as_bytes(), n.as_bytes()))
        })
        .map(|e| e.path())
        .collect();
    out.sort();
    if out.is_empty() {
        bail!("{pattern}: no file matches");
    }
    Ok(out)
}

fn stereo(args: &StereoArgs) -> anyhow::Result<()> {
    if !(args.square.is_finite() && args.square > 0.0) {
        bail!(
            "--square {}: expected a positive length in millimetres",
            args.square
        );
    }
    let (left, right) = (glob(&args.left)?, glob(&args.right)?);
    let bar = progress_bar(left.len().min(right.len()), args.json);
    let s =
        session::calibrate_stereo_with_progress(
            &left,
            &right,
            args.board,
            args.square,
            &|p| match p {
                Progress::PairDetected => bar.inc(1),
                Progress::Calibrating => bar.set_message("calibrating"),
            },
        );
    bar.finish_and_clear();
    let s = s?;
    let r = &s.result;
    let cal = StereoCalibration {
        id: format!(
            "stereo-{}x{}-{}pairs",
            args.board.cols,
            args.board.rows,
            s.used.len()
        ),
        left: r.left.intrinsics,
        right: r.right.intrinsics,
        rotation: r.rotation,
        translation: r.translation * 1e-3,
    };
    if let Some(out) = &args.out {
        let rect = Rectification::with_alpha(&cal, None);
        for path in write(out, &cal, &rect, args.format)
            .with_context(|| format!("writing {}", out.display()))?
        {
            eprintln!("wrote {}", path.display());
        }
    }
    let name = |p: &Path| p.display().to_string();
    if args.json {
        let cam = |k: &drivers::camera::Intrinsics| {
            let d = k.distortion;
            serde_json::json!({"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                "dist": [d.k1, d.k2, d.p1, d.p2, d.k3]})
        };
        let j = serde_json::json!({
            "rms_px": r.rms,
            "left": cam(&cal.left),
            "right": cam(&cal.right),
            "left_rms_px": r.left.rms,
            "right_rms_px": r.right.rms,
            "R": rows(cal.rotation.matrix()),
            "T": [cal.translation.x, cal.translation.y, cal.translation.z],
            "baseline": cal.baseline(),
            "views": s.used.iter().map(|(l, rr)| [name(l), name(rr)]).collect::<Vec<_>>(),
            "per_view_rms_px": r.per_view_rms,
            "epipolar_err_px": r.epipolar_px,
            "outlier_views": s.outliers,
            "rejected_views": s.rejected.iter().map(|x| serde_json::json!({
                "left": name(&x.left), "right": name(&x.right), "reason": x.reason})).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    for x in &s.rejected {
        println!(
            "rejected {} / {}: {}",
            name(&x.left),
            name(&x.right),
            x.reason
        );
    }
    for (i, (((l, rr), e), (el, er))) in s
        .used
        .iter()
        .zip(&r.per_view_rms)
        .zip(r.left.per_view_rms.iter().zip(&r.right.per_view_rms))
        .enumerate()
    {
        let flag = if s.outliers.contains(&i) {
            "  <- outlier (over 3x the median)"
        } else {
            ""
        };
        println!(
            "{} / {}: {e:.4} px (left alone {el:.4}, right alone {er:.4}){flag}",
            name(l),
            name(rr)
        );
    }
    println!(
        "RMS {:.6} px over {} pairs (left alone {:.6}, right alone {:.6})",
        r.rms,
        s.used.len(),
        r.left.rms,
        r.right.rms
    );
    for (side, k) in [("left", &cal.left), ("right", &cal.right)] {
        let d = k.distortion;
        println!(
            "{side:>5}: fx {:.3} fy {:.3} cx {:.3} cy {:.3} dist [{:.6}, {:.6}, {:.6}, {:.6}, {:.6}]",
            k.fx, k.fy, k.cx, k.cy, d.k1, d.k2, d.p1, d.p2, d.k3
        );
    }
    for (i, row) in rows(cal.rotation.matrix()).iter().enumerate() {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:12.8}")).collect();
        println!("{:>2} {}", if i == 0 { "R" } else { "" }, cells.join(" "));
    }
    let t = cal.translation * 1e3;
    println!("T [{:.4}, {:.4}, {:.4}] mm", t.x, t.y, t.z);
    println!("baseline {:.4} mm", cal.baseline() * 1e3);
    println!("mean epipolar error {:.4} px", r.epipolar_px);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::name_matches;

    #[test]
    fn globs_match_whole_names() {
        let m = |p: &str, n: &str| name_matches(p.as_bytes(), n.as_bytes());
        assert!(m("left*.jpg", "left01.jpg"));
        assert!(m("left*.jpg", "left.jpg"));
        assert!(m("left??.jpg", "left01.jpg"));
        assert!(!m("left??.jpg", "left1.jpg"));
        assert!(!m("left*.jpg", "right01.jpg"));
        assert!(!m("left*.jpg", "left01.jpg.bak"));
    }
}
