//! Otsu's threshold of a colour index inside a box, and the largest target-coloured region there.
//!
//! The tomato paper (001, Sec. 2.4.3) moves the match point off a leaf or branch that covers the box
//! centre: Otsu segmentation of the box, then the centroid of the largest connected fruit region. The
//! index is the crop's colour against green foliage (red minus green for red fruit, a yellowness for
//! the sugarcane node), so that Otsu's two classes are target and foliage.

use super::BoxPx;
use crate::components::Mask;
use drivers::crop::Crop;
use image::RgbImage;

/// How much a pixel looks like the crop's target rather than foliage, in -255..255.
pub fn colour_index(crop: Crop, p: [u8; 3]) -> f32 {
    let [r, g, b] = p.map(f32::from);
    match crop {
        Crop::Tomato | Crop::Goji => r - g,
        Crop::Camellia => r - 0.5 * (g + b),
        Crop::Sugarcane => 0.5 * (r + g) - b,
    }
}

/// Otsu's threshold of `values` (maximises the between-class variance over a 256-bin histogram).
pub fn otsu_threshold(values: &[f32]) -> Option<f32> {
    let (lo, hi) = values
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if values.is_empty() || hi - lo < 1e-3 {
        return None;
    }
    let bins = 256usize;
    let scale = (bins - 1) as f32 / (hi - lo);
    let mut hist = vec![0u32; bins];
    for &v in values {
        hist[((v - lo) * scale) as usize] += 1;
    }
    let total = values.len() as f64;
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &c)| i as f64 * c as f64)
        .sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0, 0.0, -1.0, 0usize);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        sum0 += t as f64 * c as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    Some(lo + (best_t as f32 + 0.5) / scale)
}

/// The target part of a box: Otsu's split of the colour index, and whether the box centre is on it.
pub struct BoxSegmentation {
    /// Target pixels (image coordinates).
    pub mask: Mask,
    pub centre_on_target: bool,
    /// Centroid of the largest connected target region, if there is one.
    pub largest_centroid: Option<(f64, f64)>,
}

/// Segments the box of `img` by Otsu on the crop's colour index.
pub fn segment_box(img: &RgbImage, b: &BoxPx, crop: Crop) -> Option<BoxSegmentation> {
    let (w, h) = (img.width(), img.height());
    let x0 = b.x1.max(0.0).floor() as u32;
    let y0 = b.y1.max(0.0).floor() as u32;
    let x1 = (b.x2.ceil() as u32).min(w.saturating_sub(1));
    let y1 = (b.y2.ceil() as u32).min(h.saturating_sub(1));
    if x1 <= x0 || y1 <= y0 {
        return None;
    }
    let mut values = Vec::with_capacity(((x1 - x0 + 1) * (y1 - y0 + 1)) as usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            values.push(colour_index(crop, img.get_pixel(x, y).0));
        }
    }
    let t = otsu_threshold(&values)?;
    let mut mask = Mask::new(w, h);
    let mut k = 0;
    for y in y0..=y1 {
        for x in x0..=x1 {
            if values[k] > t {
                mask.data[(y * w + x) as usize] = true;
            }
            k += 1;
        }
    }
    let (cx, cy) = b.centre();
    let (cx, cy) = (cx.round() as i64, cy.round() as i64);
    // The centre is on the target when most of its 3x3 neighbourhood is.
    let mut on = 0;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (x, y) = (cx + dx, cy + dy);
            if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h && mask.get(x as u32, y as u32)
            {
                on += 1;
            }
        }
    }
    let largest_centroid = mask
        .regions(1)
        .into_iter()
        .max_by_key(|r| r.area())
        .map(|r| r.centroid());
    Some(BoxSegmentation {
        mask,
        centre_on_target: on >= 5,
        largest_centroid,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn otsu_splits_two_populations_between_them() {
        let mut v = vec![10.0f32; 500];
        v.extend(std::iter::repeat_n(120.0f32, 300));
        let t = otsu_threshold(&v).unwrap();
        assert!(t > 10.0 && t < 120.0, "{t}");
    }

    #[test]
    fn a_leaf_over_the_centre_moves_the_point_to_the_fruit() {
        // A red box with a green vertical band (a leaf) through its centre, wider on the left part.
        let mut img = RgbImage::from_pixel(100, 100, image::Rgb([30, 120, 30]));
        for y in 20..80 {
            for x in 20..80 {
                let leaf = (45..56).contains(&x);
                let p = if leaf { [40, 130, 40] } else { [200, 40, 30] };
                img.put_pixel(x, y, image::Rgb(p));
            }
        }
        for y in 20..80 {
            for x in 20..45 {
                img.put_pixel(x, y, image::Rgb([40, 130, 40]));
            }
        }
        let b = BoxPx {
            x1: 20.0,
            y1: 20.0,
            x2: 79.0,
            y2: 79.0,
        };
        let s = segment_box(&img, &b, Crop::Tomato).unwrap();
        assert!(!s.centre_on_target);
        let (cx, _) = s.largest_centroid.unwrap();
        assert!(cx > 56.0, "{cx}");
    }
}
