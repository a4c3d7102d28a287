//! Class-aware greedy non-maximum suppression.
//!
//! As ultralytics' `non_max_suppression` (ultralytics/utils/nms.py) calls `torchvision.ops.nms` on boxes
//! offset by `class * 7680`: candidates in descending score, a box is dropped when its IoU with a kept
//! box of the same class exceeds the threshold; boxes of different classes never suppress each other.

/// A candidate: corners in input pixels, score, class.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
    pub score: f32,
    pub class: usize,
    /// Which row of the head it came from (to fetch its mask coefficients).
    pub index: usize,
}

impl Candidate {
    fn area(&self) -> f32 {
        (self.x2 - self.x1).max(0.0) * (self.y2 - self.y1).max(0.0)
    }

    pub fn iou(&self, o: &Candidate) -> f32 {
        let w = (self.x2.min(o.x2) - self.x1.max(o.x1)).max(0.0);
        let h = (self.y2.min(o.y2) - self.y1.max(o.y1)).max(0.0);
        let inter = w * h;
        let union = self.area() + o.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }
}

/// Keeps at most `max_det` candidates, in descending score (ties in input order).
pub fn nms(mut candidates: Vec<Candidate>, iou_threshold: f32, max_det: usize) -> Vec<Candidate> {
    candidates.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Candidate> = Vec::new();
    for c in candidates {
        if kept.len() == max_det {
            break;
        }
        if kept
            .iter()
            .all(|k| k.class != c.class || k.iou(&c) <= iou_threshold)
        {
            kept.push(c);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(x1: f32, score: f32, class: usize) -> Candidate {
        Candidate {
            x1,
            y1: 0.0,
            x2: x1 + 10.0,
            y2: 10.0,
            score,
            class,
            index: 0,
        }
    }

    #[test]
    fn overlapping_boxes_of_one_class_keep_the_best_other_classes_stay() {
        // IoU of boxes shifted by 1: 90 / 110 = 0.818; by 5: 50 / 150 = 0.33.
        let kept = nms(
            vec![
                c(1.0, 0.5, 0),
                c(0.0, 0.9, 0),
                c(1.0, 0.6, 1),
                c(5.0, 0.4, 0),
            ],
            0.7,
            300,
        );
        let got: Vec<(f32, usize)> = kept.iter().map(|k| (k.score, k.class)).collect();
        assert_eq!(got, [(0.9, 0), (0.6, 1), (0.4, 0)]);
        assert_eq!(nms(vec![c(0.0, 0.9, 0), c(5.0, 0.4, 0)], 0.3, 300).len(), 1);
        assert_eq!(nms(vec![c(0.0, 0.9, 0), c(50.0, 0.4, 0)], 0.3, 1).len(), 1);
    }
}
