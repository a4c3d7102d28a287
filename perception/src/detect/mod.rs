//! Detection with the YOLO models users train and export to ONNX, run through ONNX Runtime.
//!
//! Every reference pipeline finds its targets with a YOLO variant and hands the boxes or masks to
//! stereo matching. A [`Detector`] takes the exported file as it is: it reads the head's layout from
//! the output shapes and the ultralytics metadata ([`layout`]), letterboxes the image ([`letterbox`]),
//! runs the model through ONNX Runtime, loaded at run time from the pip wheel ([`runtime`]), and
//! decodes boxes and masks back to image pixels ([`decode`], [`nms`]). [`coco`] scores detections
//! against ground truth. The same runtime seam serves learned stereo models later.

pub mod coco;
pub mod decode;
pub mod draw;
pub mod layout;
pub mod letterbox;
pub mod nms;
pub mod runtime;

pub use decode::{Detection, Mask, Thresholds};
pub use draw::{read_image, save_drawn};
pub use layout::{Layout, Metadata};
pub use letterbox::Letterbox;
pub use runtime::{Provider, RuntimeConfig};

use image::RgbImage;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Everything that can go wrong between a file and its detections, each naming what it was about.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("{0}")]
    Runtime(String),
    #[error("{}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },
    #[error("{}: not a YOLO detector: {reason}", path.display())]
    NotADetector { path: PathBuf, reason: String },
    #[error("{}: unknown output layout {shapes}: {reason}", path.display())]
    UnknownLayout {
        path: PathBuf,
        shapes: String,
        reason: String,
    },
    #[error("{}: the model has {model} classes but {source_of_names} names {names}", path.display())]
    ClassCount {
        path: PathBuf,
        model: usize,
        names: usize,
        source_of_names: String,
    },
    #[error("{}: {reason}", path.display())]
    Image { path: PathBuf, reason: String },
    #[error("{}: inference: {reason}", path.display())]
    Inference { path: PathBuf, reason: String },
}

/// The detector's configuration (the `[detect]` table of a config file).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// The ONNX model, where a command takes it from the configuration (`harvester sim`).
    pub model: Option<PathBuf>,
    pub runtime: RuntimeConfig,
    /// Confidence threshold (a candidate is kept above it).
    pub conf: f32,
    /// IoU above which NMS drops the lower-scored box of the same class.
    pub iou: f32,
    pub max_det: usize,
    /// Class names; when given, their count must be the model's.
    pub names: Option<Vec<String>>,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        let t = Thresholds::default();
        Self {
            model: None,
            runtime: RuntimeConfig::default(),
            conf: t.conf,
            iou: t.iou,
            max_det: t.max_det,
            names: None,
        }
    }
}

/// Time of each stage of one detection.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timing {
    pub preprocess: Duration,
    pub inference: Duration,
    pub decode: Duration,
}

/// A loaded model, ready to detect.
pub struct Detector {
    session: Session,
    path: PathBuf,
    layout: Layout,
    input_name: String,
    input_hw: (usize, usize),
    names: Vec<String>,
    thresholds: Thresholds,
    input: Vec<f32>,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("path", &self.path)
            .field("layout", &self.layout)
            .field("input_hw", &self.input_hw)
            .field("classes", &self.names.len())
            .finish()
    }
}

/// `Float32 [1, 16]` rather than the whole type structure.
fn describe(t: &ValueType) -> String {
    match t {
        ValueType::Tensor { ty, shape, .. } => format!("{ty:?} {:?}", &shape[..]),
        other => format!("{other:?}"),
    }
}

impl Detector {
    /// Loads ONNX Runtime if needed, then the model, and reads its layout.
    pub fn load(path: &Path, cfg: &DetectorConfig) -> Result<Self, DetectError> {
        let model_err = |reason: String| DetectError::Model {
            path: path.to_path_buf(),
            reason,
        };
        if !path.is_file() {
            return Err(model_err("no such file".into()));
        }
        let env = runtime::environment(&cfg.runtime)?;
        let mut builder = Session::builder(env).map_err(|e| model_err(e.to_string()))?;
        let eps = cfg.runtime.execution_providers();
        if !eps.is_empty() {
            builder = builder
                .with_execution_providers(eps)
                .map_err(|e| model_err(format!("execution providers: {e}")))?;
        }
        if let Some(n) = cfg.runtime.threads {
            builder = builder
                .with_intra_threads(n)
                .map_err(|e| model_err(format!("threads: {e}")))?;
        }
        let session = builder
            .commit_from_file(path)
            .map_err(|e| model_err(format!("not a model ONNX Runtime can load: {e}")))?;
        let meta = {
            let m = session
                .metadata()
                .map_err(|e| model_err(format!("metadata: {e}")))?;
            Metadata::parse(|k| m.custom(k), path)?
        };
        let not_detector = |reason: String| DetectError::NotADetector {
            path: path.to_path_buf(),
            reason,
        };
        let [input] = session.inputs() else {
            return Err(not_detector(format!(
                "{} inputs, a YOLO export has one (images)",
                session.inputs().len()
            )));
        };
        let input_name = input.name().to_string();
        let input_hw = match input.dtype() {
            ValueType::Tensor {
                ty: TensorElementType::Float32,
                shape,
                ..
            } if shape.len() == 4 && (shape[1] == 3 || shape[1] == -1) => {
                let from_meta = meta.imgsz.map(|[h, w]| (h as i64, w as i64));
                match (shape[2], shape[3], from_meta) {
                    (h, w, _) if h > 0 && w > 0 => (h as usize, w as usize),
                    (_, _, Some((h, w))) => (h as usize, w as usize),
                    _ => {
                        return Err(not_detector(format!(
                            "input {input_name} {shape:?} has a dynamic size and no imgsz metadata"
                        )));
                    }
                }
            }
            other => {
                return Err(not_detector(format!(
                    "input {input_name} is {}, not float32 [1, 3, H, W]",
                    describe(other)
                )));
            }
        };
        let mut shapes = Vec::new();
        for o in session.outputs() {
            match o.dtype() {
                ValueType::Tensor {
                    ty: TensorElementType::Float32,
                    shape,
                    ..
                } => shapes.push(shape.to_vec()),
                other => {
                    return Err(not_detector(format!(
                        "output {} is {}, not a float32 tensor",
                        o.name(),
                        describe(other)
                    )));
                }
            }
        }
        let layout = layout::detect_layout(&shapes, input_hw, &meta, path)?;
        let model_classes = layout.classes();
        let names = match (&cfg.names, &meta.names, model_classes) {
            (Some(n), _, Some(nc)) if n.len() != nc => {
                return Err(DetectError::ClassCount {
                    path: path.to_path_buf(),
                    model: nc,
                    names: n.len(),
                    source_of_names: "the configuration".into(),
                });
            }
            (_, Some(n), Some(nc)) if n.len() != nc => {
                return Err(DetectError::ClassCount {
                    path: path.to_path_buf(),
                    model: nc,
                    names: n.len(),
                    source_of_names: "its metadata".into(),
                });
            }
            (Some(n), _, _) => n.clone(),
            (None, Some(n), _) => n.clone(),
            (None, None, nc) => (0..nc.unwrap_or(0)).map(|i| i.to_string()).collect(),
        };
        Ok(Self {
            session,
            path: path.to_path_buf(),
            layout,
            input_name,
            input_hw,
            names,
            thresholds: Thresholds {
                conf: cfg.conf,
                iou: cfg.iou,
                max_det: cfg.max_det,
            },
            input: vec![0.0; 3 * input_hw.0 * input_hw.1],
        })
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// (height, width) of the network's input.
    pub fn input_size(&self) -> (usize, usize) {
        self.input_hw
    }

    /// Class names in index order (indices as names where neither the file nor the config has them).
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The name of a class index, or the index itself past the known names.
    pub fn name(&self, class: usize) -> String {
        self.names
            .get(class)
            .cloned()
            .unwrap_or_else(|| class.to_string())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn thresholds(&self) -> Thresholds {
        self.thresholds
    }

    pub fn set_thresholds(&mut self, t: Thresholds) {
        self.thresholds = t;
    }

    /// Letterbox, inference, decoding: the detections in image pixels and the time of each stage.
    pub fn detect(&mut self, image: &RgbImage) -> Result<(Vec<Detection>, Timing), DetectError> {
        let infer_err = |path: &Path, reason: String| DetectError::Inference {
            path: path.to_path_buf(),
            reason,
        };
        let t0 = Instant::now();
        let (h, w) = self.input_hw;
        let lb = Letterbox::new(image.width(), image.height(), w as u32, h as u32);
        lb.fill(
            image.as_raw(),
            image.width(),
            image.height(),
            &mut self.input,
        );
        let t1 = Instant::now();
        let tensor = TensorRef::from_array_view(([1usize, 3, h, w], &self.input[..]))
            .map_err(|e| infer_err(&self.path, e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])
            .map_err(|e| infer_err(&self.path, e.to_string()))?;
        let t2 = Instant::now();
        let mut raw = Vec::with_capacity(outputs.len());
        for i in 0..outputs.len() {
            let (shape, data) = outputs[i]
                .try_extract_tensor::<f32>()
                .map_err(|e| infer_err(&self.path, e.to_string()))?;
            raw.push(decode::RawOutput {
                shape: &shape[..],
                data,
            });
        }
        let dets = decode::decode(
            self.layout,
            &raw,
            self.thresholds,
            &lb,
            (image.width(), image.height()),
        )
        .map_err(|e| infer_err(&self.path, e))?;
        let t3 = Instant::now();
        Ok((
            dets,
            Timing {
                preprocess: t1 - t0,
                inference: t2 - t1,
                decode: t3 - t2,
            },
        ))
    }
}
