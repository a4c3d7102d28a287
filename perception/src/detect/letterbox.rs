//! Letterbox preprocessing and its inverse, as the ultralytics tools train and export with.
//!
//! ultralytics `LetterBox(auto=False, center=True)` (ultralytics/data/augment.py): scale by
//! `gain = min(H / h, W / w)` so the aspect is kept, resize to `round(w gain) x round(h gain)` with
//! bilinear interpolation on pixel centres (OpenCV's `INTER_LINEAR`, rounded back to 8 bits), centre
//! it (`left = round(dw - 0.1)`, `top = round(dh - 0.1)`) and pad with grey 114. The network takes
//! RGB in [0, 1], planar (NCHW). `scale_boxes` undoes it: subtract the padding, divide by the gain, clip.

/// The grey of the padding (ultralytics, and YOLOv5 before it).
pub const PAD: u8 = 114;

/// Where the image went inside the network's input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Letterbox {
    pub gain: f64,
    pub left: u32,
    pub top: u32,
    /// The resized image's size inside the input.
    pub width: u32,
    pub height: u32,
    /// The network's input size.
    pub input_width: u32,
    pub input_height: u32,
}

impl Letterbox {
    pub fn new(image_width: u32, image_height: u32, input_width: u32, input_height: u32) -> Self {
        let gain = (input_height as f64 / image_height as f64)
            .min(input_width as f64 / image_width as f64);
        let width = (image_width as f64 * gain).round() as u32;
        let height = (image_height as f64 * gain).round() as u32;
        let dw = (input_width - width) as f64 / 2.0;
        let dh = (input_height - height) as f64 / 2.0;
        Self {
            gain,
            left: (dw - 0.1).round() as u32,
            top: (dh - 0.1).round() as u32,
            width,
            height,
            input_width,
            input_height,
        }
    }

    /// An input-space x back in image pixels (before clipping).
    pub fn unmap_x(&self, x: f64) -> f64 {
        (x - self.left as f64) / self.gain
    }

    pub fn unmap_y(&self, y: f64) -> f64 {
        (y - self.top as f64) / self.gain
    }

    /// Fills `out` (3 x input_height x input_width, RGB planes in [0, 1]) from an interleaved RGB image.
    pub fn fill(&self, rgb: &[u8], image_width: u32, image_height: u32, out: &mut [f32]) {
        let (iw, ih) = (self.input_width as usize, self.input_height as usize);
        let plane = iw * ih;
        assert_eq!(out.len(), 3 * plane, "input tensor size");
        assert_eq!(rgb.len(), 3 * image_width as usize * image_height as usize);
        let (w, h) = (self.width as usize, self.height as usize);
        let (left, top) = (self.left as usize, self.top as usize);
        let pad = PAD as f32 / 255.0;
        for p in out.chunks_exact_mut(plane) {
            p[..top * iw].fill(pad);
            p[(top + h) * iw..].fill(pad);
            for row in p[top * iw..(top + h) * iw].chunks_exact_mut(iw) {
                row[..left].fill(pad);
                row[left + w..].fill(pad);
            }
        }
        let src_w = image_width as usize;
        let src_row = |y: usize| &rgb[y * src_w * 3..(y + 1) * src_w * 3];
        let (r, rest) = out.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        let mut planes = [r, g, b];
        if w == src_w && h == image_height as usize {
            for y in 0..h {
                let base = (top + y) * iw + left;
                for (x, px) in src_row(y).chunks_exact(3).enumerate() {
                    for c in 0..3 {
                        planes[c][base + x] = px[c] as f32 / 255.0;
                    }
                }
            }
            return;
        }
        let xs = Taps::new(w, src_w);
        let ys = taps(h, image_height as usize);
        // Horizontally resized source rows, planar; consecutive output rows often share them.
        let mut upper = Rows::new(w);
        let mut lower = Rows::new(w);
        for (y, &(y0, y1, fy)) in ys.iter().enumerate() {
            if upper.source != Some(y0) {
                if lower.source == Some(y0) {
                    std::mem::swap(&mut upper, &mut lower);
                } else {
                    upper.fill(src_row(y0), y0, &xs);
                }
            }
            if lower.source != Some(y1) {
                lower.fill(src_row(y1), y1, &xs);
            }
            let base = (top + y) * iw + left;
            let gy = 1.0 - fy;
            for (c, p) in planes.iter_mut().enumerate() {
                for ((d, t), u) in p[base..base + w]
                    .iter_mut()
                    .zip(&upper.planes[c])
                    .zip(&lower.planes[c])
                {
                    // A convex combination of bytes lies in [0, 255]: truncating v + 0.5 rounds it
                    // to the byte OpenCV would store.
                    let v = t * gy + u * fy;
                    *d = ((v + 0.5).min(255.0) as i32) as f32 / 255.0;
                }
            }
        }
    }
}

/// Horizontal taps, split for the inner loop: byte offsets of both samples and both weights.
struct Taps {
    first: Vec<usize>,
    second: Vec<usize>,
    weight: Vec<f32>,
}

impl Taps {
    fn new(n_out: usize, n_in: usize) -> Self {
        let t = taps(n_out, n_in);
        Self {
            first: t.iter().map(|t| t.0 * 3).collect(),
            second: t.iter().map(|t| t.1 * 3).collect(),
            weight: t.iter().map(|t| t.2).collect(),
        }
    }
}

/// One source row resized horizontally, as three planes.
struct Rows {
    source: Option<usize>,
    planes: [Vec<f32>; 3],
}

impl Rows {
    fn new(w: usize) -> Self {
        Self {
            source: None,
            planes: [vec![0.0; w], vec![0.0; w], vec![0.0; w]],
        }
    }

    fn fill(&mut self, row: &[u8], source: usize, xs: &Taps) {
        self.source = Some(source);
        let [r, g, b] = &mut self.planes;
        for (x, ((&o0, &o1), &fx)) in xs.first.iter().zip(&xs.second).zip(&xs.weight).enumerate() {
            let gx = 1.0 - fx;
            let (p, q) = (&row[o0..o0 + 3], &row[o1..o1 + 3]);
            r[x] = p[0] as f32 * gx + q[0] as f32 * fx;
            g[x] = p[1] as f32 * gx + q[1] as f32 * fx;
            b[x] = p[2] as f32 * gx + q[2] as f32 * fx;
        }
    }
}

/// The two source samples and the weight of the second for each output pixel, pixel centres aligned
/// (`src = (dst + 0.5) n_in / n_out - 0.5`, clamped at the border).
fn taps(n_out: usize, n_in: usize) -> Vec<(usize, usize, f32)> {
    let scale = n_in as f32 / n_out as f32;
    (0..n_out)
        .map(|i| {
            let x = ((i as f32 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (x.floor() as usize).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, x - i0 as f32)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wide_image_is_centred_with_grey_bands_above_and_below() {
        let lb = Letterbox::new(1280, 720, 640, 640);
        assert_eq!((lb.gain, lb.width, lb.height), (0.5, 640, 360));
        assert_eq!((lb.left, lb.top), (0, 140));
        assert_eq!(lb.unmap_y(140.0), 0.0);
        assert_eq!(lb.unmap_x(320.0), 640.0);
    }

    #[test]
    fn an_odd_padding_puts_the_extra_pixel_after_the_image() {
        // 641 - 600 = 41: ultralytics puts 20 before and 21 after.
        let lb = Letterbox::new(600, 600, 600, 641);
        assert_eq!((lb.left, lb.top, lb.height), (0, 20, 600));
    }

    #[test]
    fn halving_averages_two_by_two_blocks_and_pads_with_114() {
        // 4x2 image of one colour per 2x2 block -> 2x1 inside a 2x2 input, one padded row.
        let px = |v: u8| [v, v, v];
        let rgb: Vec<u8> = [10, 30, 200, 100, 50, 70, 0, 220]
            .iter()
            .flat_map(|&v| px(v))
            .collect();
        let lb = Letterbox::new(4, 2, 2, 2);
        assert_eq!((lb.width, lb.height, lb.top), (2, 1, 0));
        let mut out = vec![0f32; 12];
        lb.fill(&rgb, 4, 2, &mut out);
        // (10 + 30 + 50 + 70) / 4 = 40; (200 + 100 + 0 + 220) / 4 = 130
        let want = [40.0 / 255.0, 130.0 / 255.0, 114.0 / 255.0, 114.0 / 255.0];
        for c in 0..3 {
            for (i, w) in want.iter().enumerate() {
                assert!(
                    (out[c * 4 + i] - w).abs() < 1e-6,
                    "{c} {i} {}",
                    out[c * 4 + i]
                );
            }
        }
    }
}
