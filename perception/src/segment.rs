//! Colour segmentation of the targets in the rectified left image.
//!
//! Each crop's target has a colour that its leaves, stalks and background do not: red fruit, orange
//! berries, the pale yellow ring of a sugarcane node. Hue and saturation are taken on the gamma-encoded
//! image, where saturation does not change with the strength of a white light, so sun and shade keep
//! the same thresholds; specular highlights (white) fall out, and the matcher and the sphere fit do not
//! miss them. The learned detectors of the papers come through the same seam later.

use crate::components::{Mask, Region};
use drivers::crop::Crop;
use image::RgbImage;

/// A box in hue (degrees, may wrap past 360), with floors on saturation and value (0..1).
#[derive(Clone, Copy, Debug)]
pub struct ColourRule {
    pub hue_from: f32,
    pub hue_to: f32,
    pub min_saturation: f32,
    pub min_value: f32,
}

impl ColourRule {
    /// The target colour of each crop in the virtual row (measured on its renders).
    pub fn for_crop(crop: Crop) -> Self {
        match crop {
            Crop::Tomato => Self {
                hue_from: 340.0,
                hue_to: 18.0,
                min_saturation: 0.5,
                min_value: 0.12,
            },
            Crop::Sugarcane => Self {
                hue_from: 40.0,
                hue_to: 70.0,
                min_saturation: 0.3,
                min_value: 0.3,
            },
            Crop::Goji => Self {
                hue_from: 0.0,
                hue_to: 30.0,
                min_saturation: 0.55,
                min_value: 0.12,
            },
            Crop::Camellia => Self {
                hue_from: 8.0,
                hue_to: 40.0,
                min_saturation: 0.45,
                min_value: 0.12,
            },
        }
    }

    pub fn matches(&self, rgb: [u8; 3]) -> bool {
        let (h, s, v) = hsv(rgb);
        let in_hue = if self.hue_from <= self.hue_to {
            h >= self.hue_from && h <= self.hue_to
        } else {
            h >= self.hue_from || h <= self.hue_to
        };
        in_hue && s >= self.min_saturation && v >= self.min_value
    }
}

/// Hue in degrees [0, 360), saturation and value in [0, 1].
pub fn hsv([r, g, b]: [u8; 3]) -> (f32, f32, f32) {
    let (r, g, b) = (r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let h = if delta <= 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / delta + 2.0)
    } else {
        60.0 * ((r - g) / delta + 4.0)
    };
    let s = if max > 0.0 { delta / max } else { 0.0 };
    (h, s, max)
}

/// The pixels of `image` that match the rule, cleaned of specks.
pub fn target_mask(image: &RgbImage, rule: &ColourRule) -> Mask {
    let mut m = Mask::new(image.width(), image.height());
    for (i, p) in image.pixels().enumerate() {
        m.data[i] = rule.matches(p.0);
    }
    m.open(1)
}

/// Gaps a crop's target regions bridge, pixels: goji berries sit apart on their cluster, so gaps of
/// up to about 14 px (10 mm at 0.5 m) are bridged, less than the 15 mm that separates neighbouring
/// clusters.
pub fn gap_closing_px(crop: Crop) -> u32 {
    match crop {
        Crop::Goji => 7,
        _ => 2,
    }
}

/// A crop's target pixels and regions.
pub struct Segmentation {
    /// Pixels of the target colour: the only ones worth matching.
    pub mask: Mask,
    /// Connected components of at least the minimum area after closing gaps, so that a target
    /// split by a stem or gaps between berries is one region; the closing may take in pixels of
    /// whatever lies in the gaps, which is why matching keeps to `mask`.
    pub regions: Vec<Region>,
}

/// Target regions of a crop in the rectified left image.
pub fn target_regions(image: &RgbImage, crop: Crop, min_area: usize) -> Segmentation {
    let mask = target_mask(image, &ColourRule::for_crop(crop));
    let regions = mask.close(gap_closing_px(crop)).regions(min_area);
    Segmentation { mask, regions }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_of_primaries() {
        assert_eq!(hsv([255, 0, 0]), (0.0, 1.0, 1.0));
        assert_eq!(hsv([0, 255, 0]).0, 120.0);
        assert_eq!(hsv([0, 0, 255]).0, 240.0);
        assert_eq!(hsv([128, 128, 128]).1, 0.0);
    }

    #[test]
    fn tomato_red_is_a_target_and_leaf_green_is_not() {
        let rule = ColourRule::for_crop(Crop::Tomato);
        assert!(rule.matches([220, 70, 55]));
        assert!(rule.matches([200, 30, 60])); // hue wraps past 360
        assert!(!rule.matches([60, 150, 40]));
        assert!(!rule.matches([250, 245, 240])); // a highlight
    }
}
