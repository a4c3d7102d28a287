//! Pixel formats (GenICam PFNC values, as GigE Vision leaders and the PixelFormat feature carry them)
//! and their conversion to 8-bit RGB.

use super::bayer::{self, Pattern};
use super::{GigeError, Result};

/// The pixel formats we decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    Mono8,
    Mono10,
    Mono12,
    Bayer8(Pattern),
    Bayer10(Pattern),
    Bayer12(Pattern),
    Rgb8,
    Bgr8,
    /// YUV 4:2:2, U Y V Y order (PFNC YUV422_8_UYVY).
    Yuv422Uyvy,
    /// YUV 4:2:2, Y U Y V order (PFNC YUV422_8).
    Yuv422Yuyv,
}

impl PixelFormat {
    /// Decodes a PFNC value (PFNC 2.x table).
    pub fn from_pfnc(v: u32) -> Result<Self> {
        use Pattern::*;
        Ok(match v {
            0x0108_0001 => Self::Mono8,
            0x0110_0003 => Self::Mono10,
            0x0110_0005 => Self::Mono12,
            0x0108_0008 => Self::Bayer8(Gr),
            0x0108_0009 => Self::Bayer8(Rg),
            0x0108_000A => Self::Bayer8(Gb),
            0x0108_000B => Self::Bayer8(Bg),
            0x0110_000C => Self::Bayer10(Gr),
            0x0110_000D => Self::Bayer10(Rg),
            0x0110_000E => Self::Bayer10(Gb),
            0x0110_000F => Self::Bayer10(Bg),
            0x0110_0010 => Self::Bayer12(Gr),
            0x0110_0011 => Self::Bayer12(Rg),
            0x0110_0012 => Self::Bayer12(Gb),
            0x0110_0013 => Self::Bayer12(Bg),
            0x0218_0014 => Self::Rgb8,
            0x0218_0015 => Self::Bgr8,
            0x0210_001F => Self::Yuv422Uyvy,
            0x0210_0032 => Self::Yuv422Yuyv,
            _ => {
                return Err(GigeError::Other(format!(
                    "pixel format 0x{v:08x} not supported"
                )));
            }
        })
    }

    /// The PFNC name, as the PixelFormat enumeration spells it.
    pub fn name(self) -> &'static str {
        use Pattern::*;
        match self {
            Self::Mono8 => "Mono8",
            Self::Mono10 => "Mono10",
            Self::Mono12 => "Mono12",
            Self::Bayer8(Rg) => "BayerRG8",
            Self::Bayer8(Gr) => "BayerGR8",
            Self::Bayer8(Gb) => "BayerGB8",
            Self::Bayer8(Bg) => "BayerBG8",
            Self::Bayer10(Rg) => "BayerRG10",
            Self::Bayer10(Gr) => "BayerGR10",
            Self::Bayer10(Gb) => "BayerGB10",
            Self::Bayer10(Bg) => "BayerBG10",
            Self::Bayer12(Rg) => "BayerRG12",
            Self::Bayer12(Gr) => "BayerGR12",
            Self::Bayer12(Gb) => "BayerGB12",
            Self::Bayer12(Bg) => "BayerBG12",
            Self::Rgb8 => "RGB8",
            Self::Bgr8 => "BGR8",
            Self::Yuv422Uyvy => "YUV422_8_UYVY",
            Self::Yuv422Yuyv => "YUV422_8",
        }
    }

    /// Bytes of one image of `w` x `h` (saturating: a leader's 32-bit geometry cannot overflow it).
    pub fn image_bytes(self, w: usize, h: usize) -> usize {
        let bpp = match self {
            Self::Mono8 | Self::Bayer8(_) => 1,
            Self::Mono10
            | Self::Mono12
            | Self::Bayer10(_)
            | Self::Bayer12(_)
            | Self::Yuv422Uyvy
            | Self::Yuv422Yuyv => 2,
            Self::Rgb8 | Self::Bgr8 => 3,
        };
        w.saturating_mul(h).saturating_mul(bpp)
    }

    /// Converts one image to interleaved 8-bit RGB; a short buffer is an error.
    pub fn to_rgb(self, w: usize, h: usize, src: &[u8]) -> Result<Vec<u8>> {
        let need = self.image_bytes(w, h);
        if src.len() < need {
            return Err(GigeError::Other(format!(
                "{} image of {w}x{h} needs {need} bytes, has {}",
                self.name(),
                src.len()
            )));
        }
        let mut out = vec![0u8; 3 * w * h];
        // 10/12-bit samples are little-endian u16 (PFNC unpacked); keep their top 8 bits.
        let top8 = |bits: u32| -> Vec<u8> {
            src[..need]
                .chunks_exact(2)
                .map(|c| (u16::from_le_bytes([c[0], c[1]]) >> (bits - 8)).min(255) as u8)
                .collect()
        };
        match self {
            Self::Mono8 => mono(&src[..need], &mut out),
            Self::Mono10 => mono(&top8(10), &mut out),
            Self::Mono12 => mono(&top8(12), &mut out),
            Self::Bayer8(p) => bayer::demosaic(p, w, h, src, &mut out),
            Self::Bayer10(p) => bayer::demosaic(p, w, h, &top8(10), &mut out),
            Self::Bayer12(p) => bayer::demosaic(p, w, h, &top8(12), &mut out),
            Self::Rgb8 => out.copy_from_slice(&src[..need]),
            Self::Bgr8 => {
                for (o, i) in out.chunks_exact_mut(3).zip(src.chunks_exact(3)) {
                    o.copy_from_slice(&[i[2], i[1], i[0]]);
                }
            }
            Self::Yuv422Uyvy | Self::Yuv422Yuyv => {
                let uyvy = self == Self::Yuv422Uyvy;
                for (o, i) in out.chunks_exact_mut(6).zip(src.chunks_exact(4)) {
                    let (u, y0, v, y1) = if uyvy {
                        (i[0], i[1], i[2], i[3])
                    } else {
                        (i[1], i[0], i[3], i[2])
                    };
                    o[..3].copy_from_slice(&yuv(y0, u, v));
                    o[3..].copy_from_slice(&yuv(y1, u, v));
                }
            }
        }
        Ok(out)
    }
}

fn mono(src: &[u8], out: &mut [u8]) {
    for (o, &v) in out.chunks_exact_mut(3).zip(src) {
        o.fill(v);
    }
}

/// BT.601 full-range YUV to RGB.
fn yuv(y: u8, u: u8, v: u8) -> [u8; 3] {
    let (y, u, v) = (f32::from(y), f32::from(u) - 128.0, f32::from(v) - 128.0);
    let c = |x: f32| x.round().clamp(0.0, 255.0) as u8;
    [
        c(y + 1.402 * v),
        c(y - 0.344 * u - 0.714 * v),
        c(y + 1.772 * u),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pfnc_names_and_conversions() {
        assert_eq!(
            PixelFormat::from_pfnc(0x0108_0009).unwrap().name(),
            "BayerRG8"
        );
        assert!(PixelFormat::from_pfnc(0xdead_beef).is_err());
        let bgr = PixelFormat::Bgr8.to_rgb(1, 1, &[1, 2, 3]).unwrap();
        assert_eq!(bgr, [3, 2, 1]);
        assert!(PixelFormat::Rgb8.to_rgb(2, 2, &[0; 5]).is_err());
        let m12 = PixelFormat::Mono12
            .to_rgb(1, 1, &(0xFFFu16).to_le_bytes())
            .unwrap();
        assert_eq!(m12, [255, 255, 255]);
        let grey = PixelFormat::Yuv422Uyvy
            .to_rgb(2, 1, &[128, 90, 128, 90])
            .unwrap();
        assert_eq!(grey, [90; 6]);
    }
}
