//! Bilinear demosaicing of 8-bit Bayer mosaics (the MV-CA060-10GC delivers BayerRG8).
//!
//! Each output pixel takes its own colour from the mosaic and the two others as the mean of the nearest
//! samples of that colour (edges clamp). Bilinear is enough for segmentation and matching at full
//! resolution; it costs a few ns a pixel.

/// The colour of the top-left 2x2 cell's first pixel, and so the mosaic's layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pattern {
    Rg,
    Gr,
    Gb,
    Bg,
}

impl Pattern {
    /// Colour channel (0 R, 1 G, 2 B) of the sample at (x, y).
    fn channel(self, x: usize, y: usize) -> usize {
        let (ox, oy) = match self {
            Pattern::Rg => (0, 0),
            Pattern::Gr => (1, 0),
            Pattern::Gb => (0, 1),
            Pattern::Bg => (1, 1),
        };
        // In the RG layout: R at (even, even), B at (odd, odd), G elsewhere.
        match ((x + ox) % 2, (y + oy) % 2) {
            (0, 0) => 0,
            (1, 1) => 2,
            _ => 1,
        }
    }
}

/// Demosaics `src` (`w * h` samples) into interleaved RGB `dst` (`3 * w * h`).
pub fn demosaic(pattern: Pattern, w: usize, h: usize, src: &[u8], dst: &mut [u8]) {
    debug_assert!(src.len() >= w * h && dst.len() >= 3 * w * h);
    for y in 0..h {
        for x in 0..w {
            let own = pattern.channel(x, y);
            let mut sum = [0u32; 3];
            let mut n = [0u32; 3];
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let xx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
                    let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                    let c = pattern.channel(xx, yy);
                    // Own colour: only the centre sample; others: their nearest ring.
                    if c == own && (dx != 0 || dy != 0) {
                        continue;
                    }
                    sum[c] += u32::from(src[yy * w + xx]);
                    n[c] += 1;
                }
            }
            let o = 3 * (y * w + x);
            for c in 0..3 {
                dst[o + c] = match (sum[c] + n[c] / 2).checked_div(n[c]) {
                    Some(v) => v as u8,
                    None => src[y * w + x],
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_colour_survives_demosaicing() {
        let (w, h) = (6, 4);
        let rgb = [200u8, 100, 50];
        for pattern in [Pattern::Rg, Pattern::Gr, Pattern::Gb, Pattern::Bg] {
            let src: Vec<u8> = (0..w * h)
                .map(|i| rgb[pattern.channel(i % w, i / w)])
                .collect();
            let mut dst = vec![0; 3 * w * h];
            demosaic(pattern, w, h, &src, &mut dst);
            assert!(dst.chunks(3).all(|p| p == rgb), "{pattern:?}");
        }
    }
}
