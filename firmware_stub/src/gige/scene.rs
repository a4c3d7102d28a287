//! `--scene`: the camera streams a render of the virtual crop row (`firmware_stub::render`) instead of
//! the test pattern: the row of `firmware_stub render --crop C --seed S` (12 targets), seen by the left
//! or right camera of the ZED 2 pair from the same place (80, 0, 460) mm looking along base +x, so that
//! two emulated cameras make a stereo pair of the same row.
//!
//! The 1280x720 render is scaled to the sensor (nearest neighbour) once at start; each frame is the
//! Width x Height window at OffsetX/OffsetY in the pixel format asked for (Mono8 as BT.601 luma,
//! Bayer by sampling each pixel's own colour of the mosaic, RGB8 as is).

use super::pattern::Format;
use anyhow::Context;
use drivers::camera::StereoCalibration;
use drivers::crop::Crop;
use image::RgbImage;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

use crate::render::{RenderOptions, StereoRenderer};
use crate::world::{RowConfig, World};

/// Which camera of the pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Side {
    Left,
    Right,
}

/// The rendered sensor image, interleaved RGB.
pub struct Scene {
    width: usize,
    rgb: Vec<u8>,
}

/// The camera pose of `firmware_stub render` (its default `--camera-mm 80 0 460`): optical axis along
/// base +x, image x along base -y, image y along base -z.
fn render_pose() -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(0.080, 0.0, 0.460),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

impl Scene {
    /// Renders the row of `crop` with `seed` and scales `side`'s image to `width` x `height`.
    pub fn render(
        crop: Crop,
        seed: u64,
        side: Side,
        width: u32,
        height: u32,
    ) -> anyhow::Result<Self> {
        let world = World::generate(&RowConfig::new(crop, 12, seed))
            .with_context(|| format!("--scene {} --scene-seed {seed}", crop.name()))?;
        let renderer = StereoRenderer::new(StereoCalibration::zed2_hd(), RenderOptions::default());
        let r = renderer.render(&world, &render_pose(), seed);
        let img = match side {
            Side::Left => r.left,
            Side::Right => r.right,
        };
        Ok(Self::from_image(&img, width, height))
    }

    /// `img` scaled to a `width` x `height` sensor (nearest neighbour).
    pub fn from_image(img: &RgbImage, width: u32, height: u32) -> Self {
        let (w, h) = (width as usize, height as usize);
        let (sw, sh) = (img.width() as usize, img.height() as usize);
        let src = img.as_raw();
        let mut rgb = vec![0; 3 * w * h];
        for y in 0..h {
            let sy = y * sh / h;
            for x in 0..w {
                let sx = x * sw / w;
                let (o, i) = (3 * (y * w + x), 3 * (sy * sw + sx));
                rgb[o..o + 3].copy_from_slice(&src[i..i + 3]);
            }
        }
        Self { width: w, rgb }
    }

    /// Writes the `w` x `h` window at (`ox`, `oy`) in `format` into `out` (resized to the frame). The
    /// camera's registers keep the window inside the sensor.
    pub fn frame(
        &self,
        out: &mut Vec<u8>,
        format: Format,
        (ox, oy, w, h): (usize, usize, usize, usize),
    ) {
        let bpp = format.bytes_per_pixel();
        out.resize(w * h * bpp, 0);
        // The colour (0 R, 1 G, 2 B) of image pixel (x, y) in each Bayer layout.
        let bayer =
            |(cx, cy): (usize, usize), x: usize, y: usize| match ((x + cx) % 2, (y + cy) % 2) {
                (0, 0) => 0,
                (1, 1) => 2,
                _ => 1,
            };
        for y in 0..h {
            for x in 0..w {
                let i = 3 * ((oy + y) * self.width + ox + x);
                let p = &self.rgb[i..i + 3];
                let o = (y * w + x) * bpp;
                match format {
                    Format::Rgb8 => out[o..o + 3].copy_from_slice(p),
                    Format::Mono8 => {
                        let l = 0.299 * f32::from(p[0])
                            + 0.587 * f32::from(p[1])
                            + 0.114 * f32::from(p[2]);
                        out[o] = l.round().clamp(0.0, 255.0) as u8;
                    }
                    Format::BayerRG8 => out[o] = p[bayer((0, 0), x, y)],
                    Format::BayerGR8 => out[o] = p[bayer((1, 0), x, y)],
                    Format::BayerGB8 => out[o] = p[bayer((0, 1), x, y)],
                    Format::BayerBG8 => out[o] = p[bayer((1, 1), x, y)],
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_and_formats_sample_the_render() {
        let s = Scene {
            width: 2,
            rgb: vec![10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120],
        };
        let mut out = Vec::new();
        s.frame(&mut out, Format::Rgb8, (1, 1, 1, 1));
        assert_eq!(out, [100, 110, 120]);
        s.frame(&mut out, Format::BayerRG8, (0, 0, 2, 2));
        assert_eq!(out, [10, 50, 80, 120]); // R G / G B
        s.frame(&mut out, Format::BayerBG8, (0, 0, 2, 2));
        assert_eq!(out, [30, 50, 80, 100]); // B G / G R
        s.frame(&mut out, Format::Mono8, (0, 0, 1, 1));
        assert_eq!(out, [18]); // 0.299*10 + 0.587*20 + 0.114*30
    }
}
