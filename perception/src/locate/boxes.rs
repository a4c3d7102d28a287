//! Detector boxes in the rectified images, and pairing left boxes with right ones.
//!
//! Pairing follows the Camellia paper (004, Sec. 2.2): a left and a right box of one fruit lie on the
//! same rows up to the detector's vertical jitter (an epipolar band of +-5 px), the right one to the
//! left of it by a disparity the depth range allows, and pairs keep the left-to-right order of the
//! fruit (sequence consistency).

use drivers::crop::Crop;
use std::fmt;

/// An axis-aligned box, pixels, x1 <= x2, y1 <= y2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxPx {
    pub x1: f64,
    pub y1: f64,
    pub x2: f64,
    pub y2: f64,
}

impl BoxPx {
    /// x1, y1, x2, y2: the layout of COCO's IoU and of the region matcher's boxes.
    pub fn corners(&self) -> [f64; 4] {
        [self.x1, self.y1, self.x2, self.y2]
    }
    pub fn centre(&self) -> (f64, f64) {
        (0.5 * (self.x1 + self.x2), 0.5 * (self.y1 + self.y2))
    }
    pub fn width(&self) -> f64 {
        self.x2 - self.x1
    }
    pub fn height(&self) -> f64 {
        self.y2 - self.y1
    }
    /// The box shifted left by `d` pixels.
    pub fn shifted(&self, d: f64) -> BoxPx {
        BoxPx {
            x1: self.x1 - d,
            x2: self.x2 - d,
            ..*self
        }
    }
}

impl fmt::Display for BoxPx {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "[{:.1}, {:.1}, {:.1}, {:.1}]",
            self.x1, self.y1, self.x2, self.y2
        )
    }
}

/// One detection in a rectified image.
#[derive(Clone, Debug)]
pub struct Detection {
    pub bbox: BoxPx,
    pub class: Crop,
    pub score: f32,
    /// Instance mask: the pixels of the target, rectified image coordinates.
    pub mask: Option<Vec<(u32, u32)>>,
}

/// What a localiser gets from the detector.
#[derive(Clone, Copy, Debug)]
pub struct Detections<'a> {
    pub left: &'a [Detection],
    /// The right image's detections, where the detector ran on both images.
    pub right: Option<&'a [Detection]>,
}

/// A box that cannot be localised: it is not finite, is inverted, or leaves the image.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("box {index} {bbox}: {why} (image {width}x{height})")]
pub struct BadBox {
    pub index: usize,
    pub bbox: BoxPx,
    pub why: &'static str,
    pub width: u32,
    pub height: u32,
}

impl Detections<'_> {
    /// Checks every box against the image size.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), BadBox> {
        for (index, d) in self.left.iter().enumerate() {
            let b = d.bbox;
            let why = if ![b.x1, b.y1, b.x2, b.y2].iter().all(|v| v.is_finite()) {
                Some("not a finite box")
            } else if b.x2 <= b.x1 || b.y2 <= b.y1 {
                Some("x2 <= x1 or y2 <= y1")
            } else if b.x1 < 0.0 || b.y1 < 0.0 || b.x2 > width as f64 || b.y2 > height as f64 {
                Some("outside the image")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(BadBox {
                    index,
                    bbox: b,
                    why,
                    width,
                    height,
                });
            }
        }
        Ok(())
    }
}

/// Vertical tolerance of the epipolar band, pixels (paper 004: 5 px above and below).
pub const EPIPOLAR_BAND_PX: f64 = 5.0;

/// Pairs each left box with a right box: same class, centres within the epipolar band, disparity in
/// `[d_min, d_max]`; the most similar pairs (row offset plus size difference) are taken first, one to
/// one, and a pair that would cross an already taken pair on overlapping rows (breaking the left-to-
/// right order) is refused. Returns, per left box, the index of its right box.
pub fn pair_boxes(
    left: &[Detection],
    right: &[Detection],
    d_min: f64,
    d_max: f64,
) -> Vec<Option<usize>> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, l) in left.iter().enumerate() {
        let (lx, ly) = l.bbox.centre();
        for (j, r) in right.iter().enumerate() {
            let (rx, ry) = r.bbox.centre();
            let d = lx - rx;
            if r.class != l.class || (ly - ry).abs() > EPIPOLAR_BAND_PX || d < d_min || d > d_max {
                continue;
            }
            let size =
                (l.bbox.width() - r.bbox.width()).abs() + (l.bbox.height() - r.bbox.height()).abs();
            candidates.push(((ly - ry).abs() + size, i, j));
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut of_left: Vec<Option<usize>> = vec![None; left.len()];
    let mut taken = vec![false; right.len()];
    for (_, i, j) in candidates {
        if of_left[i].is_some() || taken[j] {
            continue;
        }
        let crosses = of_left.iter().enumerate().any(|(k, pk)| {
            let Some(jk) = *pk else { return false };
            let rows_overlap =
                left[i].bbox.y1 < left[k].bbox.y2 && left[k].bbox.y1 < left[i].bbox.y2;
            let dl = left[i].bbox.centre().0 - left[k].bbox.centre().0;
            let dr = right[j].bbox.centre().0 - right[jk].bbox.centre().0;
            rows_overlap && dl * dr < 0.0
        });
        if !crosses {
            of_left[i] = Some(j);
            taken[j] = true;
        }
    }
    of_left
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x1: f64, y1: f64, x2: f64, y2: f64) -> Detection {
        Detection {
            bbox: BoxPx { x1, y1, x2, y2 },
            class: Crop::Tomato,
            score: 1.0,
            mask: None,
        }
    }

    #[test]
    fn boxes_pair_within_the_band_and_keep_their_order() {
        let left = [
            det(500.0, 300.0, 560.0, 360.0),
            det(600.0, 302.0, 660.0, 362.0),
        ];
        // The right boxes listed in the other order, one of them 4 px lower: still paired in order.
        let right = [
            det(430.0, 306.0, 490.0, 366.0),
            det(330.0, 300.0, 390.0, 360.0),
        ];
        assert_eq!(
            pair_boxes(&left, &right, 100.0, 250.0),
            vec![Some(1), Some(0)]
        );
        // Outside the band: no pair.
        let low = [det(330.0, 320.0, 390.0, 380.0)];
        assert_eq!(pair_boxes(&left[..1], &low, 100.0, 250.0), vec![None]);
    }

    #[test]
    fn a_box_outside_the_image_is_named() {
        let left = [det(10.0, 10.0, 50.0, 50.0), det(1270.0, 10.0, 1290.0, 50.0)];
        let dets = Detections {
            left: &left,
            right: None,
        };
        let e = dets.validate(1280, 720).unwrap_err();
        assert_eq!(e.index, 1);
        assert!(e.to_string().contains("outside the image"), "{e}");
    }
}
