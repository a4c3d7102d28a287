//! Scoring detections against ground-truth boxes the way COCO does, so that a detector's figures here
//! read like those published for YOLO models (ultralytics' `val` reports the same metrics).
//!
//! The protocol is COCO's detection evaluation (Lin et al., "Microsoft COCO: Common Objects in
//! Context", ECCV 2014; the reference implementation is pycocotools' `COCOeval`, `evaluateImg` and
//! `accumulate`):
//! - matching ([`match_image`]): per image and class, detections taken by descending score each take
//!   the unmatched ground-truth box with the highest IoU at or above the threshold; one that takes none
//!   is a false positive, unless it overlaps an ignored box (COCO's crowd, VOC's difficult object), when
//!   it counts neither for nor against;
//! - AP ([`average_precision`]): the mean over the 101 recall points 0, 0.01 .. 1 of the interpolated
//!   precision (the best precision at that recall or more; 0 where the recall is never reached);
//! - mAP50 averages AP over the classes that have ground truth at IoU 0.5, mAP50-95 over those classes
//!   and the IoU thresholds 0.50:0.05:0.95 ([`IOU_THRESHOLDS`]).
//!
//! Precision and recall are those of an operating threshold, at IoU 0.5, every class counted (a
//! detection of the wrong class is a false positive).

use super::Detection;
use serde::Serialize;

/// COCO's IoU thresholds 0.50:0.05:0.95; the first is that of mAP50, all ten that of mAP50-95.
pub const IOU_THRESHOLDS: [f64; 10] = [0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85, 0.90, 0.95];

/// The confidence down to which detections enter AP: what ultralytics' `val` uses, low enough that
/// the precision-recall curve reaches as far as the detector can go.
pub const AP_CONF: f32 = 0.001;

/// Intersection over union of two `[x1, y1, x2, y2]` boxes (0 for two empty boxes).
pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// A box of one class: a ground-truth label, or a detection without its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClassBox {
    pub class: usize,
    /// x1, y1, x2, y2 in image pixels.
    pub bbox: [f64; 4],
}

impl From<&Detection> for ClassBox {
    fn from(d: &Detection) -> Self {
        Self {
            class: d.class,
            bbox: d.bbox,
        }
    }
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

/// What one class has gathered over the images.
#[derive(Clone, Debug, Default)]
struct ClassTally {
    truths: usize,
    /// Per IoU threshold: (score, true positive) of every counted detection.
    scored: [Vec<(f32, bool)>; IOU_THRESHOLDS.len()],
}

/// The running evaluation of a set of images: add each image's ground truth and detections, then read
/// the [`Scores`]. Classes are the indices the boxes carry; a class without ground truth has no AP and
/// is left out of the means.
#[derive(Clone, Debug, Default)]
pub struct Evaluation {
    images: usize,
    ignored: usize,
    classes: Vec<ClassTally>,
    /// At the operating threshold, IoU 0.5.
    true_pos: usize,
    false_pos: usize,
}

impl Evaluation {
    pub fn new() -> Self {
        Self::default()
    }

    fn class(&mut self, c: usize) -> &mut ClassTally {
        if self.classes.len() <= c {
            self.classes.resize_with(c + 1, ClassTally::default);
        }
        &mut self.classes[c]
    }

    /// One image: its labelled and its ignored boxes, the detections down to [`AP_CONF`] (`ranked`,
    /// for AP) and those at the operating threshold (`operating`, for precision and recall).
    pub fn add(
        &mut self,
        truth: &[ClassBox],
        ignored: &[ClassBox],
        ranked: &[Detection],
        operating: &[Detection],
    ) {
        self.images += 1;
        for t in truth {
            self.class(t.class).truths += 1;
        }
        self.ignored += ignored.len();
        let boxes = |d: &[Detection]| -> Vec<(ClassBox, f32)> {
            d.iter().map(|d| (ClassBox::from(d), d.score)).collect()
        };
        let ranked = boxes(ranked);
        for (t, &th) in IOU_THRESHOLDS.iter().enumerate() {
            for (d, m) in ranked.iter().zip(match_image(&ranked, truth, ignored, th)) {
                if let Some(hit) = m {
                    self.class(d.0.class).scored[t].push((d.1, hit));
                }
            }
        }
        for m in match_image(&boxes(operating), truth, ignored, IOU_THRESHOLDS[0]) {
            match m {
                Some(true) => self.true_pos += 1,
                Some(false) => self.false_pos += 1,
                None => {}
            }
        }
    }

    /// The scores of the images added so far.
    pub fn scores(&self) -> Scores {
        // (AP at IoU 0.5, AP over the ten thresholds) of each class with ground truth.
        let per_class: Vec<(f64, f64)> = self
            .classes
            .iter()
            .filter_map(|c| {
                let ap = |t: usize| average_precision(&c.scored[t], c.truths);
                let at50 = ap(0)?;
                let all = (0..IOU_THRESHOLDS.len()).map(ap).sum::<Option<f64>>()?;
                Some((at50, all / IOU_THRESHOLDS.len() as f64))
            })
            .collect();
        let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let targets: usize = self.classes.iter().map(|c| c.truths).sum();
        let detections = self.true_pos + self.false_pos;
        Scores {
            images: self.images,
            targets,
            ignored: self.ignored,
            map50: mean(per_class.iter().map(|p| p.0).collect()),
            map50_95: mean(per_class.iter().map(|p| p.1).collect()),
            precision: (detections > 0).then(|| self.true_pos as f64 / detections as f64),
            recall: (targets > 0).then(|| self.true_pos as f64 / targets as f64),
            detections,
        }
    }
}

/// COCO's scores of a set of images.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scores {
    pub images: usize,
    /// Labelled ground-truth boxes.
    pub targets: usize,
    /// Boxes in view but ignored (too hidden to be labelled).
    pub ignored: usize,
    pub map50: Option<f64>,
    pub map50_95: Option<f64>,
    /// At the operating threshold.
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    /// Detections at the operating threshold (those on ignored boxes left out).
    pub detections: usize,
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

    fn det(class: usize, bbox: [f64; 4], score: f32) -> Detection {
        Detection {
            class,
            score,
            bbox,
            mask: None,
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

    /// Two images scored end to end, every figure worked out by hand.
    ///
    /// Class 0 has three truths: A (image 1), B and C (image 2). Its detections by score: a stray box
    /// (0.95, false positive everywhere), A exactly (0.9, true positive at every threshold), A again
    /// shifted (0.8, IoU 0.9 but A is taken: false positive), B cut to 7.2 of its 10 rows (0.7, IoU
    /// 0.72: true positive up to threshold 0.70, false from 0.75), and one on the ignored box D (0.99,
    /// not counted). C is missed.
    /// - IoU 0.50-0.70 (five thresholds): FP TP FP TP, recall 0 1/3 1/3 2/3, precision 0 1/2 1/3 1/2,
    ///   envelope 1/2 throughout: recall points 0-0.66 (67) read 1/2, AP = 33.5/101.
    /// - IoU 0.75-0.95 (five): FP TP FP FP, recall reaches 1/3 with envelope 1/2: points 0-0.33 (34)
    ///   read 1/2, AP = 17/101.
    ///
    /// so class 0's AP50-95 is (5 * 33.5 + 5 * 17) / 1010 = 0.25. Class 1 has one truth E, found
    /// exactly (0.6): AP 1 at every threshold. mAP50 = (33.5/101 + 1) / 2, mAP50-95 = (0.25 + 1) / 2.
    /// At the operating threshold 0.75 only the stray box, A and A again count (D's is ignored):
    /// precision 1/3, recall 1 of the 4 truths.
    #[test]
    fn scores_of_two_hand_made_images() {
        let a = [0.0, 0.0, 10.0, 10.0];
        let truth1 = [b(0, 0.0, 0.0, 10.0, 10.0), b(1, 40.0, 40.0, 50.0, 50.0)];
        let dets1 = [
            det(0, a, 0.9),
            det(0, [1.0, 0.0, 10.0, 10.0], 0.8),
            det(1, [40.0, 40.0, 50.0, 50.0], 0.6),
        ];
        let truth2 = [b(0, 0.0, 0.0, 10.0, 10.0), b(0, 20.0, 0.0, 30.0, 10.0)];
        let ignored2 = [b(0, 50.0, 0.0, 60.0, 10.0)];
        let dets2 = [
            det(0, [100.0, 100.0, 110.0, 110.0], 0.95),
            det(0, [0.0, 0.0, 10.0, 7.2], 0.7),
            det(0, [50.0, 0.0, 60.0, 10.0], 0.99),
        ];
        let operating = |d: &[Detection]| -> Vec<Detection> {
            d.iter().filter(|d| d.score >= 0.75).cloned().collect()
        };
        let mut eval = Evaluation::new();
        eval.add(&truth1, &[], &dets1, &operating(&dets1));
        eval.add(&truth2, &ignored2, &dets2, &operating(&dets2));
        let s = eval.scores();
        let close = |got: Option<f64>, want: f64, what: &str| {
            let got = got.unwrap_or_else(|| panic!("{what}: none"));
            assert!((got - want).abs() < 1e-12, "{what}: {got}, want {want}");
        };
        close(s.map50, (33.5 / 101.0 + 1.0) / 2.0, "mAP50");
        close(s.map50_95, (0.25 + 1.0) / 2.0, "mAP50-95");
        close(s.precision, 1.0 / 3.0, "precision");
        close(s.recall, 0.25, "recall");
        assert_eq!((s.images, s.targets, s.ignored, s.detections), (2, 4, 1, 3));
    }

    #[test]
    fn nothing_added_scores_nothing() {
        let s = Evaluation::new().scores();
        assert_eq!(
            (s.map50, s.map50_95, s.precision, s.recall),
            (None, None, None, None)
        );
        assert_eq!((s.images, s.targets, s.detections), (0, 0, 0));
    }
}
