//! From a YOLO head's raw outputs to boxes (and masks) in image pixels.
//!
//! As ultralytics' `non_max_suppression` and `scale_boxes` (ultralytics/utils/nms.py, ops.py): the best
//! class of each candidate is its class and its score (times the objectness for YOLOv5, as YOLOv5's
//! `non_max_suppression` does), candidates above the confidence threshold go through class-aware NMS,
//! and the boxes come back through the inverse letterbox, clipped to the image. Exports with NMS inside
//! are only thresholded. Masks follow `process_mask_native`: `sigmoid(coefficients . prototypes)`,
//! sampled bilinearly (pixel centres aligned) at each image pixel through the inverse letterbox,
//! cropped to the box and thresholded at 0.5 (a logit above 0).

use super::layout::Layout;
use super::letterbox::Letterbox;
use super::nms::{Candidate, nms};
use serde::Serialize;

/// Thresholds of the decoder (ultralytics' predict defaults: conf 0.25, iou 0.7, max_det 300).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Thresholds {
    pub conf: f32,
    pub iou: f32,
    pub max_det: usize,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            conf: 0.25,
            iou: 0.7,
            max_det: 300,
        }
    }
}

/// One output tensor: its shape and its values, row-major.
#[derive(Clone, Copy, Debug)]
pub struct RawOutput<'a> {
    pub shape: &'a [i64],
    pub data: &'a [f32],
}

/// A target's mask over the pixels of its box: `bits` row-major over `width x height` pixels from
/// (`x0`, `y0`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Mask {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    #[serde(skip)]
    pub bits: Vec<bool>,
}

impl Mask {
    pub fn get(&self, x: u32, y: u32) -> bool {
        x >= self.x0
            && y >= self.y0
            && x < self.x0 + self.width
            && y < self.y0 + self.height
            && self.bits[((y - self.y0) * self.width + (x - self.x0)) as usize]
    }

    pub fn area(&self) -> usize {
        self.bits.iter().filter(|b| **b).count()
    }

    /// Run lengths over the box's pixels, row-major, starting with a run of zeros (COCO's
    /// uncompressed RLE, in row order).
    pub fn runs(&self) -> Vec<usize> {
        let mut runs = Vec::new();
        let (mut value, mut length) = (false, 0usize);
        for &b in &self.bits {
            if b == value {
                length += 1;
            } else {
                runs.push(length);
                (value, length) = (b, 1);
            }
        }
        if length > 0 {
            runs.push(length);
        }
        runs
    }

    /// Intersection over union with another mask of the same image (1 when both are empty).
    pub fn iou(&self, other: &Mask) -> f64 {
        let mut inter = 0usize;
        for y in self.y0..self.y0 + self.height {
            for x in self.x0..self.x0 + self.width {
                if self.get(x, y) && other.get(x, y) {
                    inter += 1;
                }
            }
        }
        let union = self.area() + other.area() - inter;
        if union == 0 {
            1.0
        } else {
            inter as f64 / union as f64
        }
    }
}

/// One target: class index, score, corners in image pixels and, for segment heads, its mask.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Detection {
    pub class: usize,
    pub score: f32,
    /// x1, y1, x2, y2
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    pub mask: Option<Mask>,
}

/// Why the outputs of a run do not fit the layout read at load.
pub type ShapeError = String;

/// Decodes one run's outputs; `image` is the original image's (width, height).
pub fn decode(
    layout: Layout,
    outputs: &[RawOutput<'_>],
    t: Thresholds,
    lb: &Letterbox,
    image: (u32, u32),
) -> Result<Vec<Detection>, ShapeError> {
    let out = outputs.first().ok_or("no output")?;
    if out.shape.len() != 3 || out.data.len() != out.shape.iter().product::<i64>() as usize {
        return Err(format!("output shape {:?} is not [1, a, b]", out.shape));
    }
    let (a, b) = (out.shape[1] as usize, out.shape[2] as usize);
    let kept = match layout {
        Layout::AnchorFree { classes } => {
            expect(a == 4 + classes, out.shape, "4 + nc rows")?;
            nms(
                channels_first(out.data, classes, b, t.conf),
                t.iou,
                t.max_det,
            )
        }
        Layout::Segment {
            classes,
            coefficients,
        } => {
            expect(
                a == 4 + classes + coefficients,
                out.shape,
                "4 + nc + nm rows",
            )?;
            nms(
                channels_first(out.data, classes, b, t.conf),
                t.iou,
                t.max_det,
            )
        }
        Layout::Objectness { classes } => {
            expect(b == 5 + classes, out.shape, "5 + nc columns")?;
            nms(objectness(out.data, classes, a, t.conf), t.iou, t.max_det)
        }
        Layout::NmsInside { .. } => {
            expect(b == 6, out.shape, "6 columns")?;
            nms_inside(out.data, a, t)
        }
    };
    let prototypes = match layout {
        Layout::Segment { coefficients, .. } => {
            let p = outputs.get(1).ok_or("no prototype output")?;
            expect(
                p.shape.len() == 4 && p.shape[1] as usize == coefficients,
                p.shape,
                "[1, nm, H/4, W/4]",
            )?;
            Some((p, coefficients))
        }
        _ => None,
    };
    let (w, h) = (image.0 as f64, image.1 as f64);
    Ok(kept
        .into_iter()
        .map(|c| {
            let bbox = [
                lb.unmap_x(c.x1 as f64).clamp(0.0, w),
                lb.unmap_y(c.y1 as f64).clamp(0.0, h),
                lb.unmap_x(c.x2 as f64).clamp(0.0, w),
                lb.unmap_y(c.y2 as f64).clamp(0.0, h),
            ];
            let mask = prototypes.map(|(p, nm)| {
                let coeffs: Vec<f32> = (0..nm)
                    .map(|k| out.data[(a - nm + k) * b + c.index])
                    .collect();
                native_mask(&coeffs, p, bbox, lb, image)
            });
            Detection {
                class: c.class,
                score: c.score,
                bbox,
                mask,
            }
        })
        .collect())
}

fn expect(ok: bool, shape: &[i64], what: &str) -> Result<(), ShapeError> {
    if ok {
        Ok(())
    } else {
        Err(format!(
            "output shape {shape:?} does not have the {what} of the layout read at load"
        ))
    }
}

/// `[4 + nc (+ extra), n]`: best class of each candidate over contiguous class rows.
fn channels_first(data: &[f32], classes: usize, n: usize, conf: f32) -> Vec<Candidate> {
    let mut best = data[4 * n..5 * n].to_vec();
    let mut arg = vec![0usize; n];
    for c in 1..classes {
        let row = &data[(4 + c) * n..(5 + c) * n];
        for ((b, a), &v) in best.iter_mut().zip(arg.iter_mut()).zip(row) {
            if v > *b {
                *b = v;
                *a = c;
            }
        }
    }
    (0..n)
        .filter(|&i| best[i] > conf)
        .map(|i| {
            let (cx, cy, w, h) = (data[i], data[n + i], data[2 * n + i], data[3 * n + i]);
            Candidate {
                x1: cx - w / 2.0,
                y1: cy - h / 2.0,
                x2: cx + w / 2.0,
                y2: cy + h / 2.0,
                score: best[i],
                class: arg[i],
                index: i,
            }
        })
        .collect()
}

/// `[n, 5 + nc]`: objectness first, then score = objectness x class probability.
fn objectness(data: &[f32], classes: usize, n: usize, conf: f32) -> Vec<Candidate> {
    let cols = 5 + classes;
    data.chunks_exact(cols)
        .take(n)
        .enumerate()
        .filter(|(_, r)| r[4] > conf)
        .filter_map(|(i, r)| {
            let (mut score, mut class) = (r[5] * r[4], 0);
            for (c, &p) in r[6..].iter().enumerate() {
                let s = p * r[4];
                if s > score {
                    score = s;
                    class = c + 1;
                }
            }
            (score > conf).then(|| Candidate {
                x1: r[0] - r[2] / 2.0,
                y1: r[1] - r[3] / 2.0,
                x2: r[0] + r[2] / 2.0,
                y2: r[1] + r[3] / 2.0,
                score,
                class,
                index: i,
            })
        })
        .collect()
}

/// `[k, 6]`: already suppressed; keep the rows above the threshold, in their order.
fn nms_inside(data: &[f32], k: usize, t: Thresholds) -> Vec<Candidate> {
    data.chunks_exact(6)
        .take(k)
        .enumerate()
        .filter(|(_, r)| r[4] > t.conf)
        .take(t.max_det)
        .map(|(i, r)| Candidate {
            x1: r[0],
            y1: r[1],
            x2: r[2],
            y2: r[3],
            score: r[4],
            class: r[5].round().max(0.0) as usize,
            index: i,
        })
        .collect()
}

/// The mask of one box in image pixels (`process_mask_native`): pixel `x` is in the box when
/// `x1 <= x < x2`, as ultralytics' `crop_mask` compares pixel indices.
fn native_mask(
    coeffs: &[f32],
    protos: &RawOutput<'_>,
    bbox: [f64; 4],
    lb: &Letterbox,
    image: (u32, u32),
) -> Mask {
    let (mh, mw) = (protos.shape[2] as usize, protos.shape[3] as usize);
    let px0 = (bbox[0].ceil().max(0.0) as u32).min(image.0);
    let py0 = (bbox[1].ceil().max(0.0) as u32).min(image.1);
    let px1 = (bbox[2].ceil() as u32).min(image.0);
    let py1 = (bbox[3].ceil() as u32).min(image.1);
    if px1 <= px0 || py1 <= py0 {
        return Mask {
            x0: px0,
            y0: py0,
            width: 0,
            height: 0,
            bits: Vec::new(),
        };
    }
    let (sx, sy) = (
        mw as f64 / lb.input_width as f64,
        mh as f64 / lb.input_height as f64,
    );
    // Proto-grid taps of each column and row: (i0, i1, weight of i1).
    let tap = |p: u32, gain_off: f64, scale: f64, n: usize| {
        let v = (((p as f64 + 0.5) * lb.gain + gain_off) * scale - 0.5).clamp(0.0, (n - 1) as f64);
        let i0 = v.floor() as usize;
        (i0, (i0 + 1).min(n - 1), v - i0 as f64)
    };
    let cols: Vec<_> = (px0..px1).map(|x| tap(x, lb.left as f64, sx, mw)).collect();
    let rows: Vec<_> = (py0..py1).map(|y| tap(y, lb.top as f64, sy, mh)).collect();
    let (u0, u1) = (cols[0].0, cols.iter().map(|c| c.1).max().unwrap_or(0));
    let (v0, v1) = (rows[0].0, rows.iter().map(|r| r.1).max().unwrap_or(0));
    let (rw, rh) = (u1 - u0 + 1, v1 - v0 + 1);
    // Logits on the proto cells the box touches.
    let mut logit = vec![0f64; rw * rh];
    let plane = mh * mw;
    for (k, &ck) in coeffs.iter().enumerate() {
        let ck = ck as f64;
        for v in 0..rh {
            let src = &protos.data[k * plane + (v0 + v) * mw + u0..][..rw];
            for (dst, &s) in logit[v * rw..(v + 1) * rw].iter_mut().zip(src) {
                *dst += ck * s as f64;
            }
        }
    }
    let at = |v: usize, u: usize| logit[(v - v0) * rw + (u - u0)];
    let mut bits = Vec::with_capacity(cols.len() * rows.len());
    for &(r0, r1, fv) in &rows {
        for &(c0, c1, fu) in &cols {
            let top = at(r0, c0) * (1.0 - fu) + at(r0, c1) * fu;
            let bottom = at(r1, c0) * (1.0 - fu) + at(r1, c1) * fu;
            bits.push(top * (1.0 - fv) + bottom * fv > 0.0);
        }
    }
    Mask {
        x0: px0,
        y0: py0,
        width: px1 - px0,
        height: py1 - py0,
        bits,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lb() -> Letterbox {
        Letterbox::new(64, 32, 64, 64) // gain 1, 16 px bands above and below
    }

    #[test]
    fn anchor_free_rows_give_the_best_class_and_unletterboxed_corners() {
        // Three candidates, two classes; rows cx, cy, w, h, s0, s1.
        let data = [
            10.0, 40.0, 30.0, // cx
            26.0, 30.0, 26.0, // cy
            4.0, 8.0, 4.0, // w
            4.0, 8.0, 4.0, // h
            0.9, 0.1, 0.2, // class 0
            0.1, 0.8, 0.2, // class 1: the third candidate is below 0.25
        ];
        let out = RawOutput {
            shape: &[1, 6, 3],
            data: &data,
        };
        let d = decode(
            Layout::AnchorFree { classes: 2 },
            &[out],
            Thresholds::default(),
            &lb(),
            (64, 32),
        )
        .unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(
            (d[0].class, d[0].score, d[0].bbox),
            (0, 0.9, [8.0, 8.0, 12.0, 12.0])
        );
        assert_eq!((d[1].class, d[1].bbox), (1, [36.0, 10.0, 44.0, 18.0]));
    }

    #[test]
    fn yolov5_scores_are_objectness_times_class_probability() {
        let data = [
            10.0, 26.0, 4.0, 4.0, 0.5, 0.9, 0.2, // 0.45, class 0
            30.0, 26.0, 4.0, 4.0, 0.3, 0.5, 0.6, // 0.18: below 0.25
            50.0, 26.0, 4.0, 4.0, 0.2, 1.0, 1.0, // objectness below 0.25
        ];
        let out = RawOutput {
            shape: &[1, 3, 7],
            data: &data,
        };
        let d = decode(
            Layout::Objectness { classes: 2 },
            &[out],
            Thresholds::default(),
            &lb(),
            (64, 32),
        )
        .unwrap();
        assert_eq!(d.len(), 1);
        assert!((d[0].score - 0.45).abs() < 1e-6);
    }

    #[test]
    fn a_shape_other_than_the_loaded_layout_is_an_error() {
        let data = [0.0; 18];
        let out = RawOutput {
            shape: &[1, 6, 3],
            data: &data,
        };
        let e = decode(
            Layout::AnchorFree { classes: 3 },
            &[out],
            Thresholds::default(),
            &lb(),
            (64, 32),
        )
        .unwrap_err();
        assert!(e.contains("[1, 6, 3]"), "{e}");
    }

    #[test]
    fn a_mask_is_cropped_to_its_box_and_follows_the_prototype_sign() {
        // One coefficient, prototypes 16x16 over a 64x64 input: positive on the left half.
        let protos: Vec<f32> = (0..256)
            .map(|i| if i % 16 < 8 { 1.0 } else { -1.0 })
            .collect();
        let p = RawOutput {
            shape: &[1, 1, 16, 16],
            data: &protos,
        };
        let m = native_mask(&[2.0], &p, [20.0, 4.0, 44.0, 8.0], &lb(), (64, 32));
        assert_eq!((m.x0, m.y0, m.width, m.height), (20, 4, 24, 4));
        assert!(m.get(31, 5) && !m.get(32, 5) && !m.get(19, 5) && !m.get(31, 8));
        assert_eq!(m.area(), 12 * 4);
        assert_eq!(&m.runs()[..3], [0, 12, 12]);
        assert_eq!(m.iou(&m), 1.0);
    }
}
