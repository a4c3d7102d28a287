//! `harvester calibrate`: the stereo calibration files users bring, read and rectified.
//!
//! `calibrate show FILE` reads any supported file ([`drivers::camera::files`]: OpenCV FileStorage
//! YAML, ROS `camera_info` pair, the harvester's TOML, a ZED `SN<serial>.conf` at the chosen
//! resolution) and prints the Bouguet rectification as OpenCV's `stereoRectify` gives it
//! ([`perception::Rectification`]): P1, P2, Q, the baseline and the valid ROIs. `--out` writes the
//! calibration again in another format (a ZED conf to OpenCV YAML, ROS or TOML).

use anyhow::{Context, bail};
use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format, ZedResolution};
use perception::Rectification;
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
