//! A learned stereo model, exported to ONNX and run through ONNX Runtime, as the dense disparity map
//! of the `dense` and `sphere-fit` methods in place of our SGBM.
//!
//! Why: the goji paper (002) compares CREStereo and UniMatch against SGBM for its dense depth, and the
//! tomato paper (003) builds its point clouds from RAFT-Stereo; learned matchers keep a fruit's curved
//! front where a block matcher flattens it into steps. Labs export such models to ONNX, so they come
//! through the same runtime seam as the detector ([`crate::detect::runtime`]: `ort` with
//! `load-dynamic`, `libonnxruntime.so` from the pip wheel, `scripts/get_onnxruntime.sh`).
//!
//! The contract a file must meet, checked by [`StereoModel::load`]:
//! - two image inputs, named `left` and `right` (else the graph's two inputs in order), each float32
//!   `[1, 3, H, W]`, RGB, planar; pixels 0-255 unless the metadata key `harvester.input_scale` says
//!   otherwise (`"1/255"` or a number: the factor applied to 0-255 values);
//! - one disparity output (the one named `disparity`, else the first): float32 `[1, 1, H, W]` or
//!   `[1, H, W]`, the disparity of the left image in input pixels, positive
//!   (`right(x - d, y)` matches `left(x, y)`); or RAFT-Stereo's flow `[1, 2, H, W]`, whose disparity
//!   is `-flow_x` (channel 0);
//! - H and W fixed in the graph: the band of rectified rows is resized to W x H, and the output is
//!   scaled back by the width ratio and resampled bilinearly to the band; H and W dynamic: the band is
//!   fed at its own size, padded on the right and below (edge pixels repeated) to a multiple of 32,
//!   the downsampling of the usual encoders, and the output cropped back.
//!
//! Values that are not finite or negative are invalid pixels of the [`Disparity`].

use crate::detect::RuntimeConfig;
use crate::detect::runtime;
use crate::sgbm::Disparity;
use crate::sgbm::disparity::{INVALID, SCALE};
use image::RgbImage;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The metadata key of the input scaling.
pub const INPUT_SCALE_KEY: &str = "harvester.input_scale";
/// A dynamic input is padded to a multiple of this.
pub const PAD_MULTIPLE: usize = 32;

/// What can go wrong between a stereo model's file and its disparity map, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum StereoModelError {
    #[error("{0}")]
    Runtime(String),
    #[error("{}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },
    #[error("{}: not a stereo model: {reason}", path.display())]
    NotAStereoModel { path: PathBuf, reason: String },
    #[error("{}: inference: {reason}", path.display())]
    Inference { path: PathBuf, reason: String },
}

/// How the output carries the disparity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Output {
    /// `[1, H, W]` or `[1, 1, H, W]`: the disparity.
    Disparity,
    /// `[1, 2, H, W]`: optical flow, disparity = -flow_x.
    Flow,
    /// `[1, C, H, W]` with C dynamic: decided by the shape of each result.
    ByShape,
}

/// A loaded stereo model, ready to compute disparity maps.
pub struct StereoModel {
    session: Mutex<Session>,
    path: PathBuf,
    inputs: [String; 2],
    /// (height, width) fixed by the graph, or None where both are dynamic.
    input_hw: Option<(usize, usize)>,
    output: String,
    kind: Output,
    scale: f32,
}

impl std::fmt::Debug for StereoModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StereoModel")
            .field("path", &self.path)
            .field("input_hw", &self.input_hw)
            .field("scale", &self.scale)
            .finish()
    }
}

fn describe(t: &ValueType) -> String {
    match t {
        ValueType::Tensor { ty, shape, .. } => format!("{ty:?} {:?}", &shape[..]),
        other => format!("{other:?}"),
    }
}

/// `"1/255"`, `"0.5"`: a positive finite factor.
fn parse_scale(s: &str) -> Option<f32> {
    let v = match s.trim().split_once('/') {
        Some((a, b)) => a.trim().parse::<f32>().ok()? / b.trim().parse::<f32>().ok()?,
        None => s.trim().parse::<f32>().ok()?,
    };
    (v.is_finite() && v > 0.0).then_some(v)
}

fn round_up(n: usize, m: usize) -> usize {
    n.div_ceil(m) * m
}

impl StereoModel {
    /// Loads ONNX Runtime if needed (the detector's search, [`RuntimeConfig::default`]), then the
    /// model, and checks its inputs and output against the contract of the module doc.
    pub fn load(path: &Path) -> Result<Self, StereoModelError> {
        let model_err = |reason: String| StereoModelError::Model {
            path: path.to_path_buf(),
            reason,
        };
        let not_stereo = |reason: String| StereoModelError::NotAStereoModel {
            path: path.to_path_buf(),
            reason,
        };
        if !path.is_file() {
            return Err(model_err("no such file".into()));
        }
        let env = runtime::environment(&RuntimeConfig::default())
            .map_err(|e| StereoModelError::Runtime(e.to_string()))?;
        let session = Session::builder(env)
            .map_err(|e| model_err(e.to_string()))?
            .commit_from_file(path)
            .map_err(|e| {
                model_err(format!(
                    "not a model ONNX Runtime can load: {}",
                    e.to_string().replace('\n', " ")
                ))
            })?;
        let scale = match session
            .metadata()
            .map_err(|e| model_err(format!("metadata: {e}")))?
            .custom(INPUT_SCALE_KEY)
        {
            Some(v) => parse_scale(&v).ok_or_else(|| {
                model_err(format!(
                    "metadata {INPUT_SCALE_KEY} = {v:?}: expected a positive number or a/b"
                ))
            })?,
            None => 1.0,
        };
        let ins = session.inputs();
        if ins.len() != 2 {
            return Err(not_stereo(format!(
                "{} inputs, a stereo model has two (left, right)",
                ins.len()
            )));
        }
        let by_name = |n: &str| ins.iter().position(|i| i.name() == n);
        let order = match (by_name("left"), by_name("right")) {
            (Some(l), Some(r)) => [l, r],
            _ => [0, 1],
        };
        let mut shapes = Vec::new();
        for &i in &order {
            let input = &ins[i];
            match input.dtype() {
                ValueType::Tensor {
                    ty: TensorElementType::Float32,
                    shape,
                    ..
                } if shape.len() == 4
                    && matches!(shape[0], 1 | -1)
                    && matches!(shape[1], 3 | -1) =>
                {
                    shapes.push((shape[2], shape[3]))
                }
                other => {
                    return Err(not_stereo(format!(
                        "input {} is {}, not float32 [1, 3, H, W]",
                        input.name(),
                        describe(other)
                    )));
                }
            }
        }
        if shapes[0] != shapes[1] {
            return Err(not_stereo(format!(
                "inputs {} and {} differ in size: {:?} and {:?}",
                ins[order[0]].name(),
                ins[order[1]].name(),
                shapes[0],
                shapes[1]
            )));
        }
        let input_hw = match shapes[0] {
            (h, w) if h > 0 && w > 0 => Some((h as usize, w as usize)),
            (h, w) if h <= 0 && w <= 0 => None,
            (h, w) => {
                return Err(not_stereo(format!(
                    "input {} has H = {h}, W = {w}: both fixed or both dynamic",
                    ins[order[0]].name()
                )));
            }
        };
        let outs = session.outputs();
        let out = outs
            .iter()
            .find(|o| o.name() == "disparity")
            .or_else(|| outs.first())
            .ok_or_else(|| not_stereo("no output".into()))?;
        let kind = match out.dtype() {
            ValueType::Tensor {
                ty: TensorElementType::Float32,
                shape,
                ..
            } if matches!(shape[..], [1 | -1, _, _] | [1 | -1, 1 | 2 | -1, _, _]) => {
                let hw = &shape[shape.len() - 2..];
                if let Some((h, w)) = input_hw
                    && hw
                        .iter()
                        .zip([h, w])
                        .any(|(&s, n)| s > 0 && s as usize != n)
                {
                    return Err(not_stereo(format!(
                        "output {} is {:?}, the inputs are {h}x{w} (H x W): the disparity is \
                         the input's size",
                        out.name(),
                        &shape[..]
                    )));
                }
                match shape[..] {
                    [_, _, _] | [_, 1, _, _] => Output::Disparity,
                    [_, 2, _, _] => Output::Flow,
                    _ => Output::ByShape,
                }
            }
            other => {
                return Err(not_stereo(format!(
                    "output {} is {}, not float32 [1, 1, H, W], [1, H, W] or flow [1, 2, H, W]",
                    out.name(),
                    describe(other)
                )));
            }
        };
        let inputs = order.map(|i| ins[i].name().to_string());
        let output = out.name().to_string();
        Ok(Self {
            session: Mutex::new(session),
            path: path.to_path_buf(),
            inputs,
            input_hw,
            output,
            kind,
            scale,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// (height, width) the graph fixes, or None where it takes any size.
    pub fn input_size(&self) -> Option<(usize, usize)> {
        self.input_hw
    }

    /// The factor applied to 0-255 pixel values (`harvester.input_scale`, 1 by default).
    pub fn input_scale(&self) -> f32 {
        self.scale
    }

    /// The disparity map of a rectified pair (or a band of its rows), at the pair's size.
    pub fn compute(
        &self,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<Disparity, StereoModelError> {
        let err = |reason: String| StereoModelError::Inference {
            path: self.path.clone(),
            reason,
        };
        if left.dimensions() != right.dimensions() {
            return Err(err(format!(
                "the pair differs in size: left {}x{}, right {}x{}",
                left.width(),
                left.height(),
                right.width(),
                right.height()
            )));
        }
        let (bw, bh) = (left.width() as usize, left.height() as usize);
        if bw == 0 || bh == 0 {
            return Err(err("an empty image".into()));
        }
        let (h, w) = self
            .input_hw
            .unwrap_or((round_up(bh, PAD_MULTIPLE), round_up(bw, PAD_MULTIPLE)));
        let fill = |img: &RgbImage| -> Vec<f32> {
            let mut t = vec![0.0f32; 3 * h * w];
            let resized;
            let (src, (sw, sh)) = if self.input_hw.is_some() && (w, h) != (bw, bh) {
                resized = image::imageops::resize(
                    img,
                    w as u32,
                    h as u32,
                    image::imageops::FilterType::Triangle,
                );
                (&resized, (w, h))
            } else {
                (img, (bw, bh))
            };
            let raw = src.as_raw();
            for y in 0..h {
                let sy = y.min(sh - 1);
                for x in 0..w {
                    let sx = x.min(sw - 1);
                    let p = 3 * (sy * sw + sx);
                    for c in 0..3 {
                        t[(c * h + y) * w + x] = raw[p + c] as f32 * self.scale;
                    }
                }
            }
            t
        };
        let (tl, tr) = (fill(left), fill(right));
        let mut session = self
            .session
            .lock()
            .map_err(|_| err("a previous inference panicked".into()))?;
        let lt = TensorRef::from_array_view(([1usize, 3, h, w], &tl[..]))
            .map_err(|e| err(e.to_string()))?;
        let rt = TensorRef::from_array_view(([1usize, 3, h, w], &tr[..]))
            .map_err(|e| err(e.to_string()))?;
        let outputs = session
            .run(ort::inputs![self.inputs[0].as_str() => lt, self.inputs[1].as_str() => rt])
            .map_err(|e| err(e.to_string()))?;
        let (shape, data) = outputs[self.output.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(|e| err(e.to_string()))?;
        let flow = match (&shape[..], self.kind) {
            ([1, oh, ow], Output::Disparity) if (*oh, *ow) == (h as i64, w as i64) => false,
            ([1, c, oh, ow], k) if (*oh, *ow) == (h as i64, w as i64) => match (c, k) {
                (1, Output::Disparity | Output::ByShape) => false,
                (2, Output::Flow | Output::ByShape) => true,
                _ => return Err(err(format!("output {} is {:?}", self.output, &shape[..]))),
            },
            _ => {
                return Err(err(format!(
                    "output {} is {:?} for an input of {h}x{w} (H x W)",
                    self.output,
                    &shape[..]
                )));
            }
        };
        // Channel 0 is the disparity, or flow_x.
        let sign = if flow { -1.0 } else { 1.0 };
        let at = |x: usize, y: usize| sign * data[y * w + x];
        let fixed = |d: f32| -> i16 {
            let v = (d * SCALE as f32).round();
            if d.is_finite() && d >= 0.0 && v <= i16::MAX as f32 {
                v as i16
            } else {
                INVALID
            }
        };
        let mut out = Vec::with_capacity(bw * bh);
        if self.input_hw.is_some() && (w, h) != (bw, bh) {
            // Resampled to the band, in the band's pixels.
            let (sx, sy) = (w as f32 / bw as f32, h as f32 / bh as f32);
            let ratio = bw as f32 / w as f32;
            for y in 0..bh {
                let v = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (h - 1) as f32);
                let (y0, fy) = (v.floor() as usize, v.fract());
                let y1 = (y0 + 1).min(h - 1);
                for x in 0..bw {
                    let u = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (w - 1) as f32);
                    let (x0, fx) = (u.floor() as usize, u.fract());
                    let x1 = (x0 + 1).min(w - 1);
                    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
                    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
                    out.push(fixed(ratio * (top * (1.0 - fy) + bottom * fy)));
                }
            }
        } else {
            for y in 0..bh {
                out.extend((0..bw).map(|x| fixed(at(x, y))));
            }
        }
        Ok(Disparity::from_fixed(bw, bh, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_scales_parse_as_fractions_or_numbers() {
        assert_eq!(parse_scale("1/255"), Some(1.0 / 255.0));
        assert_eq!(parse_scale(" 0.5 "), Some(0.5));
        assert_eq!(parse_scale("0"), None);
        assert_eq!(parse_scale("1/0"), None);
        assert_eq!(parse_scale("half"), None);
    }

    #[test]
    fn a_missing_file_is_named() {
        let e = StereoModel::load(Path::new("/nowhere/stereo.onnx")).unwrap_err();
        assert_eq!(e.to_string(), "/nowhere/stereo.onnx: no such file");
    }
}
