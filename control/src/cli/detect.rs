//! `harvester detect`: run a YOLO model users exported to ONNX on one image ([`perception::detect`]).
//!
//! `detect --model FILE.onnx --image IMG [--conf C] [--iou I] [--json] [--draw OUT.png]` prints one row
//! a detection (class name, score, box corners in image pixels, mask area) or, with `--json`, one
//! object with the layout read from the file, the time of each stage and every detection (masks as
//! run lengths over their box). `--draw` writes the image with the masks and boxes drawn in each
//! class's colour. `--config FILE` takes the `[detect]` table of a TOML file (thresholds, class
//! `names`, and `[detect.runtime]`: `library`, `providers`, `threads`, `device_id`); the flags
//! override it. ONNX Runtime comes from `scripts/get_onnxruntime.sh` or `ORT_DYLIB_PATH`.

use anyhow::Context;
use perception::detect::{self, Detection, Detector, DetectorConfig, Provider, Timing};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct DetectArgs {
    /// The exported model (ultralytics YOLOv8/YOLO11 detect or seg, YOLOv5, or with NMS inside).
    #[arg(long)]
    pub model: PathBuf,
    /// The image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// Confidence threshold (default 0.25, or the config's).
    #[arg(long)]
    pub conf: Option<f32>,
    /// NMS IoU threshold (default 0.7, or the config's).
    #[arg(long)]
    pub iou: Option<f32>,
    /// A TOML file whose `[detect]` table configures the detector.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Execution provider, in order of preference: cpu, cuda, tensorrt (repeatable).
    #[arg(long)]
    pub provider: Vec<Provider>,
    /// Threads of one inference (ONNX Runtime's default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write the image with the detections drawn here.
    #[arg(long)]
    pub draw: Option<PathBuf>,
    /// Run the detection this many times and report the median time of each stage (for
    /// scripts/yolo_bench.py; the detections are the last run's, the same every time).
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
}

/// The `[detect]` table of a config file; other tables are left to their readers.
pub fn load_config(path: &Path) -> anyhow::Result<DetectorConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read config", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}: not TOML", path.display()))?;
    match table.get("detect") {
        Some(v) => v
            .clone()
            .try_into()
            .with_context(|| format!("{}: [detect]", path.display())),
        None => Ok(DetectorConfig::default()),
    }
}

fn check_threshold(name: &str, v: f32) -> anyhow::Result<f32> {
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        anyhow::bail!("--{name} {v}: must lie in [0, 1]")
    }
}

pub fn run(args: DetectArgs) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(p) => load_config(p)?,
        None => DetectorConfig::default(),
    };
    if let Some(c) = args.conf {
        cfg.conf = check_threshold("conf", c)?;
    }
    if let Some(i) = args.iou {
        cfg.iou = check_threshold("iou", i)?;
    }
    if !args.provider.is_empty() {
        cfg.runtime.providers = args.provider.clone();
    }
    if args.threads.is_some() {
        cfg.runtime.threads = args.threads;
    }
    // The image first: a wrong path should not wait for the model to load.
    let image = detect::read_image(&args.image)?;
    let mut detector = Detector::load(&args.model, &cfg)?;
    let mut runs = Vec::with_capacity(args.repeat.max(1));
    let mut dets = Vec::new();
    for _ in 0..args.repeat.max(1) {
        let (d, t) = detector.detect(&image)?;
        dets = d;
        runs.push(t);
    }
    let timing = median(&runs);
    if let Some(out) = &args.draw {
        detect::save_drawn(&image, &dets, out)?;
    }
    if args.json {
        let (h, w) = detector.input_size();
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        let report = json!({
            "model": args.model,
            "image": args.image,
            "image_size": [image.width(), image.height()],
            "input_size": [w, h],
            "layout": detector.layout().name(),
            "classes": detector.names(),
            "conf": short(cfg.conf),
            "iou": short(cfg.iou),
            "library": detect::runtime::loaded_library(),
            "runs": runs.len(),
            "timing_ms": {
                "total": ms(median_total(&runs)),
                "total_min": ms(runs.iter().map(|t| t.preprocess + t.inference + t.decode).min().unwrap_or_default()),
                "preprocess": ms(timing.preprocess),
                "inference": ms(timing.inference),
                "decode": ms(timing.decode),
            },
            "detections": dets.iter().map(|d| detection_json(&detector, d)).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&detector, &dets));
        println!(
            "{} detections ({}), preprocess {:.1} ms, inference {:.1} ms, decode {:.1} ms",
            dets.len(),
            detector.layout().name(),
            timing.preprocess.as_secs_f64() * 1e3,
            timing.inference.as_secs_f64() * 1e3,
            timing.decode.as_secs_f64() * 1e3
        );
    }
    Ok(())
}

/// A threshold as typed (0.25, not 0.25 widened to f64's 0.25000000372529).
fn short(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(v as f64)
}

/// The median of each stage over the runs.
fn median(runs: &[Timing]) -> Timing {
    let mid = |f: fn(&Timing) -> Duration| {
        let mut v: Vec<Duration> = runs.iter().map(f).collect();
        v.sort();
        v[v.len() / 2]
    };
    Timing {
        preprocess: mid(|t| t.preprocess),
        inference: mid(|t| t.inference),
        decode: mid(|t| t.decode),
    }
}

/// The median of the whole step (preprocess + inference + decode) over the runs.
fn median_total(runs: &[Timing]) -> Duration {
    let mut v: Vec<Duration> = runs
        .iter()
        .map(|t| t.preprocess + t.inference + t.decode)
        .collect();
    v.sort();
    v[v.len() / 2]
}

fn detection_json(detector: &Detector, d: &Detection) -> serde_json::Value {
    let mut v = json!({
        "class": d.class,
        "name": detector.name(d.class),
        "score": d.score,
        "box": d.bbox,
    });
    if let Some(m) = &d.mask {
        v["mask"] = json!({
            "x0": m.x0, "y0": m.y0, "width": m.width, "height": m.height,
            "area": m.area(), "runs": m.runs(),
        });
    }
    v
}

fn table(detector: &Detector, dets: &[Detection]) -> String {
    let mut s = format!(
        "{:>4}  {:<16} {:>6}  {:>8} {:>8} {:>8} {:>8}  {:>8}\n",
        "#", "class", "score", "x1", "y1", "x2", "y2", "mask px"
    );
    for (i, d) in dets.iter().enumerate() {
        let [x1, y1, x2, y2] = d.bbox;
        let mask = d.mask.as_ref().map_or("-".into(), |m| m.area().to_string());
        s += &format!(
            "{i:>4}  {:<16} {:>6.3}  {x1:>8.1} {y1:>8.1} {x2:>8.1} {y2:>8.1}  {mask:>8}\n",
            detector.name(d.class),
            d.score
        );
    }
    s
}
