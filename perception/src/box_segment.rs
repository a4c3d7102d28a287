//! A target's region from its detection box: a colour model fitted to each box against its own
//! surroundings, in place of a fixed hue rule.
//!
//! A hue rule measured on one row fails on the next: half-ripe fruit are green-yellow towards the
//! stem, Camellia hangs over soil and bark of its own red-brown, and over- or under-exposure and a
//! white balance move every hue (issue 16). The detector has already said where the target is, so the
//! colours that belong to it can be learnt from the box itself: the pixels of a ring around the box
//! are background, the pixels near the box's centre are target, and every pixel of the box goes to
//! whichever of the two colour histograms explains it better. The target histogram is learnt again
//! from the pixels so labelled, a few times (the iterated colour models of GrabCut, Rother,
//! Kolmogorov and Blake, SIGGRAPH 2004, with histograms for the Gaussian mixtures and without the
//! graph cut: the opening and the connected components below do its smoothing).
//!
//! The histograms bin the gamma-encoded RGB in 16 levels a channel. Written here: imageproc has
//! thresholds and morphology but no colour model.
//!
//! Its weakness is a colour found only inside the box: a leaf wholly within it is learnt as target
//! with the fruit (seen on the nominal row: two tomatoes of 120 fitted 34-36 mm too near when every
//! box went through this model), and so is a touching neighbour of the target's colour (one tomato
//! 45 mm off on seeds 1-10 where it replaced a rule region that filled its box). So it steps in
//! only where the crop's fixed rule gave no region for a box ([`crate::locate::region`]), and the
//! fit's trimming of points off the surface does the rest.

use crate::components::{Mask, Region};
use image::RgbImage;

/// Levels a channel in the colour histograms.
const LEVELS: usize = 16;
const BINS: usize = LEVELS * LEVELS * LEVELS;
/// Width of the background ring around the box, as a fraction of the box's mean side (at least
/// [`MIN_RING_PX`]).
const RING_FRACTION: f64 = 0.2;
const MIN_RING_PX: f64 = 4.0;
/// The first target samples: the ellipse inscribed in the box, shrunk by this factor.
const SEED_ELLIPSE: f64 = 0.6;
/// Relabelling rounds after the first.
const ROUNDS: usize = 3;

/// The region of one box: its pixels in image coordinates, and the window of the image its mask
/// covers.
pub struct BoxRegion {
    pub region: Region,
    /// The target's pixels within the window (set only inside the box).
    pub mask: Mask,
    /// The window's top-left pixel in the image.
    pub origin: (u32, u32),
    /// Connected pieces pooled into the region (more than one where a leaf or stem cuts it).
    pub pieces: usize,
}

impl BoxRegion {
    /// Whether image pixel (x, y) is a target pixel of the (eroded by `margin`) mask.
    pub fn inner(&self, margin: u32) -> impl Fn(u32, u32) -> bool + Sync + '_ {
        let m = self.mask.erode(margin);
        let (x0, y0) = self.origin;
        move |x, y| {
            x >= x0
                && y >= y0
                && x - x0 < m.width
                && y - y0 < m.height
                && m.data[((y - y0) * m.width + (x - x0)) as usize]
        }
    }
}

/// A box and the window of the image around it that holds its ring.
struct Window {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
    /// The box, clipped to the image.
    bx: [u32; 4],
    centre: (f64, f64),
    half: (f64, f64),
}

impl Window {
    fn of(image: &RgbImage, bbox: [f64; 4]) -> Option<Self> {
        let (w, h) = (image.width() as f64, image.height() as f64);
        let side = ((bbox[2] - bbox[0]) + (bbox[3] - bbox[1])) / 2.0;
        // Also refuses a NaN box.
        if side.is_nan() || side < 2.0 {
            return None;
        }
        let ring = (side * RING_FRACTION).max(MIN_RING_PX);
        let clamp = |v: f64, hi: f64| v.clamp(0.0, hi) as u32;
        let bx = [
            clamp(bbox[0], w),
            clamp(bbox[1], h),
            clamp(bbox[2], w),
            clamp(bbox[3], h),
        ];
        if bx[2] <= bx[0] || bx[3] <= bx[1] {
            return None;
        }
        Some(Self {
            x0: clamp(bbox[0] - ring, w),
            y0: clamp(bbox[1] - ring, h),
            x1: clamp(bbox[2] + ring, w),
            y1: clamp(bbox[3] + ring, h),
            bx,
            centre: ((bbox[0] + bbox[2]) / 2.0, (bbox[1] + bbox[3]) / 2.0),
            half: ((bbox[2] - bbox[0]) / 2.0, (bbox[3] - bbox[1]) / 2.0),
        })
    }

    fn in_box(&self, x: u32, y: u32) -> bool {
        x >= self.bx[0] && x < self.bx[2] && y >= self.bx[1] && y < self.bx[3]
    }

    /// Whether pixel (x, y)'s centre lies in the box's inscribed ellipse scaled by `s`.
    fn in_ellipse(&self, x: u32, y: u32, s: f64) -> bool {
        let dx = (x as f64 + 0.5 - self.centre.0) / (self.half.0 * s);
        let dy = (y as f64 + 0.5 - self.centre.1) / (self.half.1 * s);
        dx * dx + dy * dy <= 1.0
    }
}

fn bin([r, g, b]: [u8; 3]) -> usize {
    let q = |v: u8| v as usize * LEVELS / 256;
    (q(r) * LEVELS + q(g)) * LEVELS + q(b)
}

/// Normalised histogram with add-half smoothing, so a colour unseen by both models is undecided
/// rather than a division by zero.
fn density(counts: &[u32], total: usize) -> Vec<f32> {
    let norm = 1.0 / (total as f32 + 0.5 * BINS as f32);
    counts.iter().map(|&c| (c as f32 + 0.5) * norm).collect()
}

/// The target's region within `bbox` (x1, y1, x2, y2, pixels, the right and bottom edges
/// exclusive) of `image`: pieces of at least `min_piece` pixels after an opening of one pixel and a
/// closing of `close` pixels, those that reach into the box's central ellipse pooled; `None` where
/// none does.
pub fn box_region(
    image: &RgbImage,
    bbox: [f64; 4],
    close: u32,
    min_piece: usize,
) -> Option<BoxRegion> {
    let win = Window::of(image, bbox)?;
    let (wx0, wy0, wx1, wy1) = (win.x0, win.y0, win.x1, win.y1);
    let [bx0, by0, bx1, by1] = win.bx;
    let (ww, wh) = (wx1 - wx0, wy1 - wy0);
    let in_ellipse = |x: u32, y: u32, s: f64| win.in_ellipse(x, y, s);
    let in_box = |x: u32, y: u32| win.in_box(x, y);
    let colour = |x: u32, y: u32| bin(image.get_pixel(x, y).0);

    // The ring's colours are the background's in every round; the box's own non-target pixels
    // join them once labelled.
    let mut ring_counts = vec![0u32; BINS];
    let mut ring_total = 0usize;
    let mut fg_counts = vec![0u32; BINS];
    let mut fg_total = 0usize;
    for y in wy0..wy1 {
        for x in wx0..wx1 {
            if !in_box(x, y) {
                ring_counts[colour(x, y)] += 1;
                ring_total += 1;
            } else if in_ellipse(x, y, SEED_ELLIPSE) {
                fg_counts[colour(x, y)] += 1;
                fg_total += 1;
            }
        }
    }
    if ring_total == 0 || fg_total == 0 {
        return None;
    }
    let mut mask = Mask::new(ww, wh);
    let (mut bg_counts, mut bg_total) = (ring_counts.clone(), ring_total);
    for _ in 0..=ROUNDS {
        let (fg, bg) = (density(&fg_counts, fg_total), density(&bg_counts, bg_total));
        let mut next_fg = vec![0u32; BINS];
        let mut next_fg_total = 0usize;
        let (mut next_bg, mut next_bg_total) = (ring_counts.clone(), ring_total);
        for y in by0..by1 {
            for x in bx0..bx1 {
                let c = colour(x, y);
                let is_target = fg[c] > bg[c];
                mask.data[((y - wy0) * ww + (x - wx0)) as usize] = is_target;
                if is_target {
                    next_fg[c] += 1;
                    next_fg_total += 1;
                } else {
                    next_bg[c] += 1;
                    next_bg_total += 1;
                }
            }
        }
        if next_fg_total == 0 {
            return None;
        }
        (fg_counts, fg_total, bg_counts, bg_total) =
            (next_fg, next_fg_total, next_bg, next_bg_total);
    }
    let mask = mask.open(1);
    let pieces: Vec<Region> = mask
        .close(close)
        .regions(min_piece)
        .into_iter()
        .filter(|r| {
            r.pixels
                .iter()
                .any(|&(x, y)| in_ellipse(x + wx0, y + wy0, 0.5))
        })
        .collect();
    if pieces.is_empty() {
        return None;
    }
    // The closing bridged the pieces' gaps; the pixels matched are the opened mask's.
    let mut pixels = Vec::new();
    let mut bb = [u32::MAX, u32::MAX, 0, 0];
    for p in &pieces {
        for &(x, y) in &p.pixels {
            if mask.get(x, y) {
                let (ix, iy) = (x + wx0, y + wy0);
                pixels.push((ix, iy));
                bb = [bb[0].min(ix), bb[1].min(iy), bb[2].max(ix), bb[3].max(iy)];
            }
        }
    }
    if pixels.is_empty() {
        return None;
    }
    Some(BoxRegion {
        pieces: pieces.len(),
        region: Region { pixels, bbox: bb },
        mask,
        origin: (wx0, wy0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    /// A disc of `fruit` colour over `ground`, with a band of `leaf` across it and beyond the box.
    fn scene(fruit: [u8; 3], ground: [u8; 3], leaf: [u8; 3]) -> RgbImage {
        RgbImage::from_fn(200, 160, |x, y| {
            let (dx, dy) = (x as f64 - 100.0, y as f64 - 80.0);
            if (70..78).contains(&x) && (20..140).contains(&y) {
                Rgb(leaf)
            } else if dx * dx + dy * dy <= 40.0 * 40.0 {
                Rgb(fruit)
            } else {
                Rgb(ground)
            }
        })
    }

    #[test]
    fn a_fruit_the_colour_of_no_rule_is_cut_from_its_ground() {
        // A green-yellow fruit over a red-brown soil, which no crop's rule takes for target.
        let img = scene([150, 160, 40], [110, 60, 35], [40, 110, 30]);
        let r = box_region(&img, [60.0, 40.0, 141.0, 121.0], 2, 20).unwrap();
        // The leaf reaches beyond the box, so the ring holds its colour: it is background. It
        // cuts off a sliver of the disc that does not reach the box's centre: not pooled.
        let fruit = [150, 160, 40];
        let right_part = img
            .enumerate_pixels()
            .filter(|(x, _, p)| *x >= 78 && p.0 == fruit)
            .count() as f64;
        let area = r.region.area() as f64;
        assert!(
            (area / right_part - 1.0).abs() < 0.03,
            "area {area} vs {right_part}"
        );
        assert!(r.region.pixels.iter().all(|&(x, _)| x >= 78));
        assert_eq!(r.pieces, 1);
        let inner = r.inner(2);
        assert!(inner(100, 80) && !inner(100, 41) && !inner(5, 5));
    }

    #[test]
    fn a_box_of_nothing_but_ground_gives_no_region() {
        let img = RgbImage::from_pixel(100, 100, Rgb([110, 60, 35]));
        assert!(box_region(&img, [30.0, 30.0, 70.0, 70.0], 2, 20).is_none());
        assert!(box_region(&img, [30.0, 30.0, 30.5, 70.0], 2, 20).is_none());
    }
}
