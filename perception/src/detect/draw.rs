//! Images in and out of the detector: reading one, and drawing its detections for a person to check.
//!
//! Each class gets a colour of ultralytics' 20-colour palette (`ultralytics.utils.plotting.Colors`);
//! a mask is blended at half strength, a box is a 2 px outline.

use super::{DetectError, Detection};
use image::{Rgb, RgbImage};
use std::path::Path;

const PALETTE: [[u8; 3]; 20] = [
    [0x04, 0x2A, 0xFF],
    [0x0B, 0xDB, 0xEB],
    [0xF3, 0xF3, 0xF3],
    [0x00, 0xDF, 0xB7],
    [0x11, 0x1F, 0x68],
    [0xFF, 0x6F, 0xDD],
    [0xFF, 0x44, 0x4F],
    [0xCC, 0xED, 0x00],
    [0x00, 0xF3, 0x44],
    [0xBD, 0x00, 0xFF],
    [0x00, 0xB4, 0xFF],
    [0xDD, 0x00, 0xBA],
    [0x00, 0xFF, 0xFF],
    [0x26, 0xC0, 0x00],
    [0x01, 0xFF, 0xB3],
    [0x7D, 0x24, 0xFF],
    [0x7B, 0x00, 0x68],
    [0xFF, 0x1B, 0x6C],
    [0xFC, 0x6D, 0x2F],
    [0xA2, 0xFF, 0x0B],
];

/// The colour of a class.
pub fn colour(class: usize) -> [u8; 3] {
    PALETTE[class % PALETTE.len()]
}

/// Reads a PNG or JPEG as 8-bit RGB; an unreadable file is an error naming it.
pub fn read_image(path: &Path) -> Result<RgbImage, DetectError> {
    let err = |e: &dyn std::fmt::Display| DetectError::Image {
        path: path.to_path_buf(),
        reason: format!("cannot read image: {e}"),
    };
    // The format from the content, not the file name.
    image::ImageReader::open(path)
        .map_err(|e| err(&e))?
        .with_guessed_format()
        .map_err(|e| err(&e))?
        .decode()
        .map(|i| i.to_rgb8())
        .map_err(|e| err(&e))
}

/// Draws masks (half-strength blend) and then box outlines onto the image.
pub fn draw(image: &mut RgbImage, detections: &[Detection]) {
    let (w, h) = image.dimensions();
    for d in detections {
        let c = colour(d.class);
        if let Some(m) = &d.mask {
            for y in m.y0..(m.y0 + m.height).min(h) {
                for x in m.x0..(m.x0 + m.width).min(w) {
                    if m.get(x, y) {
                        let p = image.get_pixel_mut(x, y);
                        for k in 0..3 {
                            p[k] = ((p[k] as u16 + c[k] as u16) / 2) as u8;
                        }
                    }
                }
            }
        }
    }
    for d in detections {
        let c = Rgb(colour(d.class));
        let [x1, y1, x2, y2] = d.bbox.map(|v| v.round() as i64);
        for t in 0..2 {
            for x in x1..=x2 {
                put(image, x, y1 + t, c);
                put(image, x, y2 - t, c);
            }
            for y in y1..=y2 {
                put(image, x1 + t, y, c);
                put(image, x2 - t, y, c);
            }
        }
    }
}

fn put(image: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < image.width() && (y as u32) < image.height() {
        image.put_pixel(x as u32, y as u32, c);
    }
}

/// Writes the image with its detections drawn (PNG, or JPEG by the file's extension).
pub fn save_drawn(
    image: &RgbImage,
    detections: &[Detection],
    out: &Path,
) -> Result<(), DetectError> {
    let mut canvas = image.clone();
    draw(&mut canvas, detections);
    canvas.save(out).map_err(|e| DetectError::Image {
        path: out.to_path_buf(),
        reason: format!("cannot write image: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::Mask;

    #[test]
    fn a_box_outline_and_its_mask_are_drawn_in_the_class_colour() {
        let mut img = RgbImage::from_pixel(20, 20, Rgb([0, 0, 0]));
        let d = Detection {
            class: 1,
            score: 0.9,
            bbox: [4.0, 4.0, 15.0, 15.0],
            mask: Some(Mask {
                x0: 8,
                y0: 8,
                width: 2,
                height: 1,
                bits: vec![true, false],
            }),
        };
        draw(&mut img, &[d]);
        let c = colour(1);
        assert_eq!(img.get_pixel(4, 10).0, c);
        assert_eq!(img.get_pixel(14, 10).0, c);
        assert_eq!(img.get_pixel(8, 8).0, c.map(|v| v / 2));
        assert_eq!(img.get_pixel(9, 8).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(1, 1).0, [0, 0, 0]);
    }
}
