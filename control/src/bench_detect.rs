//! `harvester bench detect`: the detector on held-out renders of the virtual row, scored against the
//! renderer's ground truth.
//!
//! `bench detect [--crop C] [--images N] [--seed S] [--model FILE] [--conf C] [--threads T]
//! [--width W --height H] [--domain nominal|shifted] [--json]` renders N views a crop with scene seeds S..S+N-1 through
//! `firmware_stub::dataset` (the generator of the training data, so the same lens, light, pose and
//! occlusion draws) at W x H (default 1280x720, the simulated camera's size). Those seeds must lie below
//! `firmware_stub::dataset::TRAINING_SEEDS`, where the training and validation scenes start: the model
//! has never seen them. Ground truth is the box of each target's visible pixels; targets too hidden to
//! be labelled are "ignored" as COCO's crowd / VOC's difficult objects: a detection on one counts
//! neither for nor against.
//!
//! Scores are COCO's (Lin et al. 2014; pycocotools `COCOeval`), computed by
//! [`perception::detect::coco`]: mAP50 and mAP50-95 from every detection down to confidence
//! [`AP_CONF`] (what ultralytics' `val` does); precision and recall at the operating threshold `--conf`
//! (default 0.25, every class counted: a tomato boxed as camellia is a false positive). Timing is that
//! of the operating-threshold run: the median a frame of letterboxing, ONNX Runtime inference and
//! decoding with NMS.

use anyhow::{Context, bail};
use firmware_stub::dataset::{self, CLASSES, Generator, Labelled, Sample, TRAINING_SEEDS};
use firmware_stub::world::Domain;
use perception::detect::coco::{AP_CONF, ClassBox, Evaluation, Scores, iou};
use perception::detect::{Detection, Detector, DetectorConfig, Thresholds, Timing};
use perception::localize::RegionStereo;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct BenchDetectArgs {
    /// tomato | sugarcane | goji | camellia | all (default).
    #[arg(long)]
    pub crop: Option<String>,
    /// Held-out images a crop.
    #[arg(long, default_value_t = 25)]
    pub images: usize,
    /// Scene seed of the first image (image k uses seed + k); below the training seeds.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The detector (ONNX, the virtual row's four classes).
    #[arg(long, default_value = "models/virtual_row.onnx")]
    pub model: PathBuf,
    /// Confidence threshold of the operating point (precision, recall, timing).
    #[arg(long, default_value_t = 0.25)]
    pub conf: f32,
    /// Threads of one inference (ONNX Runtime's default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 720)]
    pub height: u32,
    /// nominal | shifted: held-out rows of today, or of the shifted domain
    /// (`firmware_stub::world`'s module doc).
    #[arg(long, value_enum, default_value_t = Domain::Nominal)]
    pub domain: Domain,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// One set of images: COCO's evaluation, the operating run's timing of each frame and the mask IoU
/// of each target it found.
#[derive(Default)]
struct Tally {
    eval: Evaluation,
    timings: Vec<Timing>,
    mask_ious: Vec<f64>,
}

impl Tally {
    fn report(&self) -> Report {
        let mid = |f: fn(&Timing) -> Duration| {
            let mut v: Vec<f64> = self
                .timings
                .iter()
                .map(|t| f(t).as_secs_f64() * 1e3)
                .collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        };
        let n = self.mask_ious.len();
        Report {
            scores: self.eval.scores(),
            masks: n,
            mask_iou: (n > 0).then(|| self.mask_ious.iter().sum::<f64>() / n as f64),
            ms_per_frame: StageMs {
                preprocess: mid(|t| t.preprocess),
                inference: mid(|t| t.inference),
                decode: mid(|t| t.decode),
                total: mid(|t| t.preprocess + t.inference + t.decode),
            },
        }
    }
}

/// Median milliseconds a frame of each stage.
#[derive(Serialize, Debug)]
pub struct StageMs {
    pub preprocess: f64,
    pub inference: f64,
    pub decode: f64,
    pub total: f64,
}

#[derive(Serialize, Debug)]
pub struct Report {
    #[serde(flatten)]
    pub scores: Scores,
    /// Targets the operating point found (box IoU at least [`MASK_MATCH_IOU`], same class), and
    /// the mean IoU of their masks ([`mask_ious`]) with the renderer's visible pixels.
    pub masks: usize,
    pub mask_iou: Option<f64>,
    pub ms_per_frame: StageMs,
}

/// Box IoU at which a detection is a target's for its mask (COCO's mAP50 threshold).
pub const MASK_MATCH_IOU: f64 = 0.5;

/// The mask IoU of each labelled target of `s` that a detection of `found` boxes (the best box IoU
/// of its class, at least [`MASK_MATCH_IOU`]): the region the box's own colour model finds in the
/// detection's box (`RegionStereo::box_region`, the mask region-fit matches where the crop's
/// colour rule gives none) against the pixels the renderer shows of that target; a box the model
/// finds no region in scores 0.
fn mask_ious(s: &Sample, found: &[Detection], region: &RegionStereo) -> Vec<f64> {
    s.labels
        .iter()
        .filter_map(|l| {
            let truth = [l.x1, l.y1, l.x2, l.y2];
            let det = found
                .iter()
                .filter(|d| d.class == l.class)
                .map(|d| (iou(&truth, &d.bbox), d))
                .filter(|(o, _)| *o >= MASK_MATCH_IOU)
                .max_by(|a, b| a.0.total_cmp(&b.0))?
                .1;
            let id = l.target_id as u32 + 1;
            let Some(found) = region.box_region(&s.image, s.crop, det.bbox) else {
                return Some(0.0);
            };
            let px = &found.region.pixels;
            let inter = px.iter().filter(|&&(x, y)| s.ids.get(x, y) == id).count();
            Some(inter as f64 / (px.len() + l.visible_px - inter).max(1) as f64)
        })
        .collect()
}

fn class_boxes(labels: &[Labelled]) -> Vec<ClassBox> {
    labels
        .iter()
        .map(|l| ClassBox {
            class: l.class,
            bbox: [l.x1, l.y1, l.x2, l.y2],
        })
        .collect()
}

pub fn run(args: BenchDetectArgs) -> anyhow::Result<()> {
    if args.images == 0 {
        bail!("--images 0: expected at least one image");
    }
    if !(0.0..=1.0).contains(&args.conf) {
        bail!("--conf {}: must lie in [0, 1]", args.conf);
    }
    let last = args.seed.saturating_add(args.images as u64 - 1);
    if last >= TRAINING_SEEDS {
        bail!(
            "--seed {} --images {}: scenes {}-{last} reach the training and validation scenes \
             (seeds {TRAINING_SEEDS} and above); held-out scenes lie below",
            args.seed,
            args.images,
            args.seed
        );
    }
    let crops = dataset::parse_crops(args.crop.as_deref().unwrap_or("all"))?;
    let generator = Generator::new(args.width, args.height)?.in_domain(args.domain);
    let mut cfg = DetectorConfig::default();
    cfg.runtime.threads = args.threads;
    let mut detector = Detector::load(&args.model, &cfg)?;
    let want: Vec<&str> = CLASSES.iter().map(|c| c.name()).collect();
    if detector.names() != want.as_slice() {
        bail!(
            "{}: classes {:?} are not the virtual row's {want:?}",
            args.model.display(),
            detector.names()
        );
    }
    let operating = Thresholds {
        conf: args.conf,
        ..detector.thresholds()
    };
    let low = Thresholds {
        conf: AP_CONF,
        ..operating
    };
    let region = RegionStereo::default();
    let mut total = Tally::default();
    let mut by_crop = BTreeMap::new();
    for &crop in &crops {
        let mut tally = Tally::default();
        for k in 0..args.images {
            let seed = args.seed + k as u64;
            let s = generator
                .sample(crop, seed)
                .with_context(|| format!("{crop} scene {seed}"))?;
            let (truth, ignored) = (class_boxes(&s.labels), class_boxes(&s.ignored));
            detector.set_thresholds(operating);
            let (op, timing) = detector.detect(&s.image)?;
            detector.set_thresholds(low);
            let (all, _) = detector.detect(&s.image)?;
            let masks = mask_ious(&s, &op, &region);
            for t in [&mut tally, &mut total] {
                t.eval.add(&truth, &ignored, &all, &op);
                t.timings.push(timing);
                t.mask_ious.extend_from_slice(&masks);
            }
        }
        by_crop.insert(crop.name().to_string(), tally.report());
    }
    let (h, w) = detector.input_size();
    let all = total.report();
    if args.json {
        let doc = serde_json::json!({
            "command": std::iter::once("harvester".to_string())
                .chain(std::env::args().skip(1))
                .collect::<Vec<_>>()
                .join(" "),
            "model": args.model,
            "input_size": [w, h],
            "image_size": [args.width, args.height],
            "seeds": [args.seed, last],
            "domain": args.domain.name(),
            "conf": args.conf,
            "iou_nms": operating.iou,
            "threads": args.threads,
            "crops": by_crop,
            "all": all,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        println!(
            "{} ({}x{} input), {}x{} held-out renders of the {} row, scene seeds {}-{last}, conf {}",
            args.model.display(),
            w,
            h,
            args.width,
            args.height,
            args.domain,
            args.seed,
            args.conf
        );
        println!(
            "{:<10} {:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>7} {:>8} {:>8} {:>8} {:>8}",
            "crop",
            "images",
            "targets",
            "mAP50",
            "mAP50-95",
            "precision",
            "recall",
            "det",
            "prep ms",
            "infer ms",
            "dec ms",
            "mask IoU"
        );
        let rows = by_crop
            .iter()
            .map(|(k, v)| (k.as_str(), v))
            .chain((crops.len() > 1).then_some(("all", &all)));
        let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.3}"));
        for (name, r) in rows {
            println!(
                "{:<10} {:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>7} {:>8.2} {:>8.2} {:>8.2} {:>8}",
                name,
                r.scores.images,
                r.scores.targets,
                f(r.scores.map50),
                f(r.scores.map50_95),
                f(r.scores.precision),
                f(r.scores.recall),
                r.scores.detections,
                r.ms_per_frame.preprocess,
                r.ms_per_frame.inference,
                r.ms_per_frame.decode,
                f(r.mask_iou)
            );
        }
    }
    Ok(())
}
