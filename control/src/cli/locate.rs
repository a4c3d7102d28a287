//! `harvester locate`: one stereo pair, a calibration and the detector's boxes in, camera-frame
//! targets out, by any method of the localisation seam ([`perception::locate`]).
//!
//! The pair is rectified with the calibration (Bouguet, as OpenCV's stereoRectify with no scaling)
//! unless `--rectified` says it already was, with the same rectification; boxes are in the pixels of
//! the (rectified) left image the command works on.

use anyhow::{Context, bail};
use drivers::camera::files::{self, ZedResolution};
use drivers::crop::Crop;
use perception::Rectification;
use perception::localize::RectifiedPair;
use perception::locate::cloud::DenseSource;
use perception::locate::{self, BoxPx, Detection, Detections};
use perception::stereo_model::StereoModel;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct LocateArgs {
    #[arg(long)]
    pub left: PathBuf,
    #[arg(long)]
    pub right: PathBuf,
    /// Stereo calibration: OpenCV YAML, ROS camera_info (left file), TOML or ZED SN<serial>.conf.
    #[arg(long)]
    pub calib: PathBuf,
    /// Resolution of a ZED conf: 2K, FHD, HD or VGA.
    #[arg(long, default_value = "HD")]
    pub resolution: ZedResolution,
    /// The images are already rectified with this calibration.
    #[arg(long)]
    pub rectified: bool,
    /// Boxes in the left image: [{"x1":..,"y1":..,"x2":..,"y2":..,"class":"tomato"}].
    #[arg(long)]
    pub boxes: PathBuf,
    /// Boxes in the right image, same layout (census and lbp-ncc pair them with the left ones;
    /// without them the right boxes are inferred by correlation).
    #[arg(long)]
    pub right_boxes: Option<PathBuf>,
    /// sift-homography | census | dense | sphere-fit | lbp-ncc | region-fit
    #[arg(long, default_value = "lbp-ncc")]
    pub method: String,
    /// A learned stereo model (ONNX: inputs left, right [1,3,H,W]; output disparity [1,1,H,W]) for
    /// the disparity map of dense and sphere-fit, in place of SGBM.
    #[arg(long)]
    pub stereo_model: Option<PathBuf>,
    /// Print one JSON array.
    #[arg(long)]
    pub json: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxIn {
    x1: f64,
    y1: f64,
    x2: f64,
    y2: f64,
    class: String,
    #[serde(default = "one")]
    score: f32,
}

fn one() -> f32 {
    1.0
}

#[derive(Serialize)]
struct TargetOut {
    index: usize,
    class: String,
    ok: bool,
    /// Camera frame (left, unrectified), millimetres.
    xyz_mm: Option<[f64; 3]>,
    radius_mm: Option<f64>,
    /// Standard deviations along the camera axes, millimetres.
    sigma_mm: Option<[f64; 3]>,
    flags: Vec<String>,
    error: Option<String>,
}

fn read_boxes(path: &Path) -> anyhow::Result<Vec<Detection>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let raw: Vec<BoxIn> = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a JSON array of boxes", path.display()))?;
    raw.into_iter()
        .enumerate()
        .map(|(i, b)| {
            let class: Crop = b
                .class
                .parse()
                .map_err(|e| anyhow::anyhow!("{}: box {i}: class: {e}", path.display()))?;
            Ok(Detection {
                bbox: BoxPx {
                    x1: b.x1,
                    y1: b.y1,
                    x2: b.x2,
                    y2: b.y2,
                },
                class,
                score: b.score,
                mask: None,
            })
        })
        .collect()
}

fn read_image(path: &Path) -> anyhow::Result<image::RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("{}: cannot read the image", path.display()))?
        .to_rgb8())
}

pub fn run(args: LocateArgs) -> anyhow::Result<()> {
    let source = match &args.stereo_model {
        Some(path) if !matches!(args.method.as_str(), "dense" | "sphere-fit") => bail!(
            "--stereo-model {}: only dense and sphere-fit use a disparity map, not {}",
            path.display(),
            args.method
        ),
        Some(path) => DenseSource::Model(Arc::new(StereoModel::load(path)?)),
        None => DenseSource::Sgbm,
    };
    let method = locate::method_with(&args.method, &source).ok_or_else(|| {
        anyhow::anyhow!(
            "--method {:?}: unknown (expected one of: {})",
            args.method,
            locate::METHODS.join(", ")
        )
    })?;
    let cal = files::load(&args.calib, Some(args.resolution))?;
    let (left, right) = (read_image(&args.left)?, read_image(&args.right)?);
    if left.dimensions() != right.dimensions() {
        bail!(
            "{} is {}x{} but {} is {}x{}: a stereo pair has one size",
            args.left.display(),
            left.width(),
            left.height(),
            args.right.display(),
            right.width(),
            right.height()
        );
    }
    if left.dimensions() != (cal.left.width, cal.left.height) {
        bail!(
            "{}: the images are {}x{}, the calibration is for {}x{}",
            args.calib.display(),
            left.width(),
            left.height(),
            cal.left.width,
            cal.left.height
        );
    }
    let rect = Rectification::new(&cal);
    let (l, r) = if args.rectified {
        (left, right)
    } else {
        rect.rectify_pair(&left, &right)
    };
    let dets = read_boxes(&args.boxes)?;
    let right_dets = args.right_boxes.as_deref().map(read_boxes).transpose()?;
    let detections = Detections {
        left: &dets,
        right: right_dets.as_deref(),
    };
    detections
        .validate(l.width(), l.height())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.boxes.display()))?;
    if let Some(right) = right_dets.as_deref() {
        Detections {
            left: right,
            right: None,
        }
        .validate(l.width(), l.height())
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.right_boxes.as_ref().unwrap().display()))?;
    }
    let pair = RectifiedPair {
        rectification: &rect,
        left: &l,
        right: &r,
    };
    let results = method.locate(&pair, &detections);
    let out: Vec<TargetOut> = results
        .into_iter()
        .enumerate()
        .map(|(index, res)| {
            let class = dets[index].class.name().to_string();
            match res {
                Ok(t) => TargetOut {
                    index,
                    class,
                    ok: true,
                    xyz_mm: Some((t.centre.coords * 1e3).into()),
                    radius_mm: Some(t.radius * 1e3),
                    sigma_mm: Some([0, 1, 2].map(|k| t.covariance[(k, k)].max(0.0).sqrt() * 1e3)),
                    flags: t
                        .flags
                        .iter()
                        .map(|f| serde_json::to_value(f).map_or(String::new(), |v| v.to_string()))
                        .map(|s| s.trim_matches('"').to_string())
                        .collect(),
                    error: None,
                },
                Err(e) => TargetOut {
                    index,
                    class,
                    ok: false,
                    xyz_mm: None,
                    radius_mm: None,
                    sigma_mm: None,
                    flags: Vec::new(),
                    error: Some(e.to_string()),
                },
            }
        })
        .collect();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{:>3}  {:<9}  {:>24}  {:>7}  {:>20}  flags / error",
        "box", "class", "camera XYZ (mm)", "r (mm)", "sigma XYZ (mm)"
    );
    for t in &out {
        match (t.xyz_mm, t.radius_mm, t.sigma_mm) {
            (Some([x, y, z]), Some(r), Some([sx, sy, sz])) => println!(
                "{:>3}  {:<9}  {x:8.1}{y:8.1}{z:8.1}  {r:7.1}  {sx:6.2}{sy:7.2}{sz:7.2}  {}",
                t.index,
                t.class,
                t.flags.join(", ")
            ),
            _ => println!(
                "{:>3}  {:<9}  {:>24}  {:>7}  {:>20}  {}",
                t.index,
                t.class,
                "-",
                "-",
                "-",
                t.error.as_deref().unwrap_or("")
            ),
        }
    }
    Ok(())
}
