//! A disparity map: fixed point in 1/16 px (OpenCV's `StereoMatcher::DISP_SCALE`), negative where
//! invalid, and its files: PFM (Middlebury's float format, `inf` where unknown) and 16-bit PNG in
//! KITTI's convention (`round(256 d)`, 0 where unknown).

use super::SgbmError;
use image::{ImageBuffer, Luma};
use std::io::Write;
use std::path::Path;

/// Fixed-point steps per pixel.
pub const SCALE: i16 = 16;
/// The fixed-point value of an invalid pixel.
pub const INVALID: i16 = -1;

/// A dense disparity map of the left image: `right(x - d, y)` matches `left(x, y)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Disparity {
    width: usize,
    height: usize,
    data: Vec<i16>,
}

impl Disparity {
    /// A map from fixed-point values (1/16 px, negative = invalid), row-major.
    pub fn from_fixed(width: usize, height: usize, data: Vec<i16>) -> Self {
        assert_eq!(data.len(), width * height, "disparity data size");
        Self {
            width,
            height,
            data,
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The fixed-point values, row-major.
    pub fn fixed(&self) -> &[i16] {
        &self.data
    }

    /// The disparity at a pixel in px, None where invalid.
    pub fn get(&self, x: usize, y: usize) -> Option<f32> {
        let v = self.data[y * self.width + x];
        (v >= 0).then(|| v as f32 / SCALE as f32)
    }

    /// The share of pixels with a disparity.
    pub fn valid_fraction(&self) -> f64 {
        let n = self.data.iter().filter(|&&v| v >= 0).count();
        n as f64 / self.data.len().max(1) as f64
    }

    /// Writes `.pfm` or `.png` by the file's extension.
    pub fn write(&self, path: &Path) -> Result<(), SgbmError> {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("pfm") => self.write_pfm(path),
            Some(e) if e.eq_ignore_ascii_case("png") => self.write_png(path),
            _ => Err(write_error(path, "the file must end in .pfm or .png")),
        }
    }

    /// Portable float map, one channel, little-endian, bottom row first; `inf` where invalid.
    pub fn write_pfm(&self, path: &Path) -> Result<(), SgbmError> {
        let mut bytes = format!("Pf\n{} {}\n-1.0\n", self.width, self.height).into_bytes();
        bytes.reserve(self.data.len() * 4);
        for row in self.data.chunks_exact(self.width).rev() {
            for &v in row {
                let f = if v >= 0 {
                    v as f32 / SCALE as f32
                } else {
                    f32::INFINITY
                };
                bytes.extend_from_slice(&f.to_le_bytes());
            }
        }
        std::fs::File::create(path)
            .and_then(|mut f| f.write_all(&bytes))
            .map_err(|e| write_error(path, &e.to_string()))
    }

    /// 16-bit grey PNG, `round(256 d)` (KITTI), 0 where invalid, so a valid 0 px reads back as
    /// invalid; disparities must be below 256 px.
    pub fn write_png(&self, path: &Path) -> Result<(), SgbmError> {
        let mut px = Vec::with_capacity(self.data.len());
        for &v in &self.data {
            px.push(if v >= 0 {
                let k = v as u32 * (256 / SCALE as u32);
                u16::try_from(k).map_err(|_| {
                    write_error(
                        path,
                        "a disparity of 256 px or more does not fit a 16-bit PNG; use .pfm",
                    )
                })?
            } else {
                0
            });
        }
        let img: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_raw(self.width as u32, self.height as u32, px)
                .ok_or_else(|| write_error(path, "image size"))?;
        img.save(path)
            .map_err(|e| write_error(path, &e.to_string()))
    }

    /// Reads a 16-bit PNG in the convention of [`Disparity::write_png`] (KITTI's; Middlebury and
    /// OpenCV maps can be converted to it), rounding to 1/16 px.
    pub fn read_png(path: &Path) -> Result<Self, SgbmError> {
        let read_error = |message: String| SgbmError::Read {
            path: path.to_path_buf(),
            message,
        };
        let img = image::open(path).map_err(|e| read_error(e.to_string()))?;
        let image::DynamicImage::ImageLuma16(img) = img else {
            return Err(read_error(format!(
                "a disparity PNG is 16-bit grey, this one is {:?}",
                img.color()
            )));
        };
        let step = (256 / SCALE) as u32;
        let data = img
            .as_raw()
            .iter()
            .map(|&v| {
                if v == 0 {
                    INVALID
                } else {
                    ((v as u32 + step / 2) / step) as i16
                }
            })
            .collect();
        Ok(Self::from_fixed(
            img.width() as usize,
            img.height() as usize,
            data,
        ))
    }
}

fn write_error(path: &Path, message: &str) -> SgbmError {
    SgbmError::Write {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_and_pfm_has_its_layout() {
        let dir = std::env::temp_dir().join(format!("sgbm-disp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let d = Disparity::from_fixed(3, 2, vec![2, 16 * 100 + 3, INVALID, 8, 16 * 255 + 15, 1]);
        let png = dir.join("d.png");
        d.write(&png).unwrap();
        assert_eq!(Disparity::read_png(&png).unwrap(), d);
        assert_eq!(d.get(1, 0), Some(100.0 + 3.0 / 16.0));
        assert_eq!(d.get(2, 0), None);
        assert!((d.valid_fraction() - 5.0 / 6.0).abs() < 1e-12);

        let pfm = dir.join("d.pfm");
        d.write(&pfm).unwrap();
        let bytes = std::fs::read(&pfm).unwrap();
        let header = b"Pf\n3 2\n-1.0\n";
        assert_eq!(&bytes[..header.len()], header);
        let f =
            |i: usize| f32::from_le_bytes(bytes[header.len() + 4 * i..][..4].try_into().unwrap());
        // Bottom row first.
        assert_eq!(f(0), 0.5);
        assert_eq!(f(3), 0.125);
        assert_eq!(f(5), f32::INFINITY);

        let e = d.write(&dir.join("d.tif")).unwrap_err();
        assert!(e.to_string().contains("d.tif"), "{e}");
        let big = Disparity::from_fixed(1, 1, vec![16 * 256]);
        assert!(big.write(&png).unwrap_err().to_string().contains("256 px"));
    }
}
