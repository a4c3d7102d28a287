//! `harvester bench detect`: the detector on held-out renders of the virtual row, scored against the
//! renderer's ground truth.
//!
//! `bench detect [--crop C] [--images N] [--seed S] [--model FILE] [--conf C] [--threads T]
//! [--width W --height H] [--json]` renders N views a crop with scene seeds S..S+N-1 through
//! `firmware_stub::dataset` (the generator of the training data, so the same lens, light, pose and
//! occlusion draws) at W x H (default 1280x720, the simulated camera's size). Those seeds must lie below
//! `firmware_stub::dataset::TRAINING_SEEDS`, where the training and validation scenes start: the model
//! has never seen them. Ground truth is the box of each target's visible pixels; targets too hidden to
//! be labelled are "ignored" as COCO's crowd / VOC's difficult objects: a detection on one counts
//! neither for nor against.
//!
//! Scores, COCO's definitions (Lin et al. 2014; pycocotools `COCOeval`): detections of a class are
//! sorted by score and greedily matched to the unmatched ground-truth box of that class with the
//! highest IoU at or above a threshold; AP is the mean over the 101 recall points 0, 0.01 .. 1 of the
//! interpolated precision (the best precision at that recall or more, 0 where the recall is never
//! reached); mAP50 averages it over classes at IoU 0.5, mAP50-95 over classes and IoU 0.50:0.05:0.95.
//! AP uses every detection down to confidence 0.001 (what ultralytics' `val` does); precision and
//! recall are at the operating threshold `--conf` (default 0.25, every class counted: a tomato boxed
//! as camellia is a false positive). Timing is that of the operating-threshold run: the median a frame
//! of letterboxing, ONNX Runtime inference and decoding with NMS.

use anyhow::{Context, bail};
use firmware_stub::dataset::{self, CLASSES, Generator, Labelled, TRAINING_SEEDS};
use perception::detect::{Detection, Detector, DetectorConfig, Thresholds, Timing};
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
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// IoU thresholds of mAP50-95.
const IOUS: [f64; 10] = [0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85, 0.90, 0.95];
/// The confidence down to which AP is computed.
const AP_CONF: f32 = 0.001;

/// Intersection over union of two `[x1, y1, x2, y2]` boxes.
pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// A box of one class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClassBox {
    pub class: usize,
    pub bbox: [f64; 4],
}

/// COCO's greedy matching of one image at one IoU threshold: for each detection (any order; they are
/// taken by descending score), `Some(true)` when it takes an unmatched ground-truth box of its class,
/// `Some(false)` when it is a false positive, `None` when it only overlaps an ignored box.
pub fn match_image(
    dets: &[(ClassBox, f32)],
    truth: &[ClassBox],
    ignored: &[ClassBox],
    threshold: f64,
) -> Vec<Option<bool>> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].1.total_cmp(&dets[a].1));
    let mut taken = vec![false; truth.len()];
    let mut out = vec![Some(false); dets.len()];
    for i in order {
        let d = &dets[i].0;
        let best = truth
            .iter()
            .enumerate()
            .filter(|(g, t)| !taken[*g] && t.class == d.class)
            .map(|(g, t)| (g, iou(&d.bbox, &t.bbox)))
            .filter(|&(_, v)| v >= threshold)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((g, _)) = best {
            taken[g] = true;
            out[i] = Some(true);
        } else if ignored
            .iter()
            .any(|t| t.class == d.class && iou(&d.bbox, &t.bbox) >= threshold)
        {
            out[i] = None;
        }
    }
    out
}

/// COCO's 101-point interpolated average precision of scored outcomes (true positive or not) against
/// `truths` ground-truth boxes; `None` without ground truth.
pub fn average_precision(scored: &[(f32, bool)], truths: usize) -> Option<f64> {
    if truths == 0 {
        return None;
    }
    let mut s = scored.to_vec();
    // Stable: equal scores keep their order, as numpy's mergesort in pycocotools.
    s.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut recall = Vec::with_capacity(s.len());
    let mut precision = Vec::with_capacity(s.len());
    for &(_, hit) in &s {
        if hit {
            tp += 1;
        } else {
            fp += 1;
        }
        recall.push(tp as f64 / truths as f64);
        precision.push(tp as f64 / (tp + fp) as f64);
    }
    for i in (1..precision.len()).rev() {
        precision[i - 1] = precision[i - 1].max(precision[i]);
    }
    let sum: f64 = (0..=100)
        .map(|k| {
            let r = k as f64 / 100.0;
            let i = recall.partition_point(|&x| x < r);
            precision.get(i).copied().unwrap_or(0.0)
        })
        .sum();
    Some(sum / 101.0)
}

/// The running tallies of a set of images.
#[derive(Default)]
struct Tally {
    images: usize,
    truths: [usize; CLASSES.len()],
    ignored: usize,
    /// Per class and IoU threshold: (score, true positive) of every counted detection down to AP_CONF.
    scored: Vec<Vec<Vec<(f32, bool)>>>,
    /// At the operating threshold, IoU 0.5.
    true_pos: usize,
    false_pos: usize,
    timings: Vec<Timing>,
}

impl Tally {
    fn new() -> Self {
        Self {
            scored: vec![vec![Vec::new(); IOUS.len()]; CLASSES.len()],
            ..Self::default()
        }
    }

    fn add(
        &mut self,
        truth: &[ClassBox],
        ignored: &[ClassBox],
        all: &[Detection],
        op: &[Detection],
    ) {
        self.images += 1;
        for t in truth {
            self.truths[t.class] += 1;
        }
        self.ignored += ignored.len();
        let boxes = |d: &[Detection]| -> Vec<(ClassBox, f32)> {
            d.iter()
                .map(|d| {
                    let bbox = d.bbox;
                    (
                        ClassBox {
                            class: d.class,
                            bbox,
                        },
                        d.score,
                    )
                })
                .collect()
        };
        let all = boxes(all);
        for (t, &th) in IOUS.iter().enumerate() {
            for (d, m) in all.iter().zip(match_image(&all, truth, ignored, th)) {
                if let Some(hit) = m {
                    self.scored[d.0.class][t].push((d.1, hit));
                }
            }
        }
        for m in match_image(&boxes(op), truth, ignored, IOUS[0]) {
            match m {
                Some(true) => self.true_pos += 1,
                Some(false) => self.false_pos += 1,
                None => {}
            }
        }
    }

    fn report(&self) -> Report {
        let classes: Vec<usize> = (0..CLASSES.len()).filter(|&c| self.truths[c] > 0).collect();
        let ap = |c: usize, t: usize| {
            average_precision(&self.scored[c][t], self.truths[c]).expect("class has ground truth")
        };
        let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let targets: usize = self.truths.iter().sum();
        let mid = |f: fn(&Timing) -> Duration| {
            let mut v: Vec<f64> = self
                .timings
                .iter()
                .map(|t| f(t).as_secs_f64() * 1e3)
                .collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        };
        Report {
            images: self.images,
            targets,
            ignored: self.ignored,
            map50: mean(classes.iter().map(|&c| ap(c, 0)).collect()),
            map50_95: mean(
                classes
                    .iter()
                    .map(|&c| (0..IOUS.len()).map(|t| ap(c, t)).sum::<f64>() / IOUS.len() as f64)
                    .collect(),
            ),
            precision: (self.true_pos + self.false_pos > 0)
                .then(|| self.true_pos as f64 / (self.true_pos + self.false_pos) as f64),
            recall: (targets > 0).then(|| self.true_pos as f64 / targets as f64),
            detections: self.true_pos + self.false_pos,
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
    pub images: usize,
    /// Labelled ground-truth boxes.
    pub targets: usize,
    /// Targets in view but too hidden to be labelled.
    pub ignored: usize,
    pub map50: Option<f64>,
    pub map50_95: Option<f64>,
    /// At the operating threshold.
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    /// Detections at the operating threshold (those on ignored targets left out).
    pub detections: usize,
    pub ms_per_frame: StageMs,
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
    let generator = Generator::new(args.width, args.height)?;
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
    let mut total = Tally::new();
    let mut by_crop = BTreeMap::new();
    for &crop in &crops {
        let mut tally = Tally::new();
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
            for t in [&mut tally, &mut total] {
                t.add(&truth, &ignored, &all, &op);
                t.timings.push(timing);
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
            "conf": args.conf,
            "iou_nms": operating.iou,
            "threads": args.threads,
            "crops": by_crop,
            "all": all,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        println!(
            "{} ({}x{} input), {}x{} held-out renders, scene seeds {}-{last}, conf {}",
            args.model.display(),
            w,
            h,
            args.width,
            args.height,
            args.seed,
            args.conf
        );
        println!(
            "{:<10} {:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>7} {:>8} {:>8} {:>8}",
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
            "dec ms"
        );
        let rows = by_crop
            .iter()
            .map(|(k, v)| (k.as_str(), v))
            .chain((crops.len() > 1).then_some(("all", &all)));
        let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.3}"));
        for (name, r) in rows {
            println!(
                "{:<10} {:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>7} {:>8.2} {:>8.2} {:>8.2}",
                name,
                r.images,
                r.targets,
                f(r.map50),
                f(r.map50_95),
                f(r.precision),
                f(r.recall),
                r.detections,
                r.ms_per_frame.preprocess,
                r.ms_per_frame.inference,
                r.ms_per_frame.decode
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(class: usize, x1: f64, y1: f64, x2: f64, y2: f64) -> ClassBox {
        ClassBox {
            class,
            bbox: [x1, y1, x2, y2],
        }
    }

    #[test]
    fn ap_of_a_hand_computed_ranking() {
        // Two truths; ranked TP, FP, TP: recall 0.5 0.5 1, precision 1 0.5 2/3, envelope 1 2/3 2/3.
        // Recall points 0-0.50 (51 of them) read 1, 0.51-1 (50) read 2/3: (51 + 100/3) / 101.
        let ap = average_precision(&[(0.7, true), (0.9, true), (0.8, false)], 2).unwrap();
        assert!((ap - (51.0 + 100.0 / 3.0) / 101.0).abs() < 1e-12, "{ap}");
        // Half the truths found, first: 51 points at precision 1.
        let half = average_precision(&[(0.9, true)], 2).unwrap();
        assert!((half - 51.0 / 101.0).abs() < 1e-12);
        assert_eq!(average_precision(&[(0.9, true), (0.8, true)], 2), Some(1.0));
        assert_eq!(average_precision(&[(0.9, false)], 1), Some(0.0));
        assert_eq!(average_precision(&[], 0), None);
    }

    #[test]
    fn matching_is_greedy_by_score_per_class_and_spares_ignored_boxes() {
        let truth = [b(0, 0.0, 0.0, 10.0, 10.0), b(1, 20.0, 0.0, 30.0, 10.0)];
        let ignored = [b(0, 40.0, 0.0, 50.0, 10.0)];
        let dets = [
            (b(0, 1.0, 0.0, 10.0, 10.0), 0.6), // IoU 0.9 with truth 0, but ranked second
            (b(0, 0.0, 0.0, 10.0, 10.0), 0.9), // takes truth 0
            (b(0, 20.0, 0.0, 30.0, 10.0), 0.8), // right place, wrong class
            (b(0, 40.0, 0.0, 50.0, 10.0), 0.7), // on the ignored box
            (b(1, 22.0, 0.0, 30.0, 10.0), 0.5), // IoU 0.8 with truth 1
        ];
        let at50 = match_image(&dets, &truth, &ignored, 0.5);
        assert_eq!(
            at50,
            vec![Some(false), Some(true), Some(false), None, Some(true)]
        );
        let at85 = match_image(&dets, &truth, &ignored, 0.85);
        assert_eq!(at85[4], Some(false), "IoU 0.8 misses at 0.85");
        assert!((iou(&dets[4].0.bbox, &truth[1].bbox) - 0.8).abs() < 1e-12);
    }
}
