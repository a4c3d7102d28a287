//! `harvester replay`: perception again on a recording's frames, with its calibration, compared
//! with what the run found: regression testing of perception on field data (issue 17).
//!
//! A recording holds each capture's rectified pair as PNG (lossless, so the pixels are the ones
//! perception saw; see [`crate::recording`]), the request (crop, where a second look expected its
//! target) and the targets found, at full precision, on `/perception`; the stereo calibration is
//! its attachment, from which the same [`Rectification`] is rebuilt. The same method and model
//! give the recorded targets again; another method (or model) shows its differences, target by
//! target. Targets are paired with the recorded ones of the same capture nearest first, one to
//! one, within [`PAIR_RADIUS_M`].

use crate::config::Config;
use crate::finder::Finder;
use crate::recording::read::{self, Contents};
use crate::recording::topics::{self, PerceptionMessage, TargetJson};
use crate::remeasure::Expected;
use crate::runner::TargetFinder;
use drivers::crop::Crop;
use handeye::Point;
use perception::Rectification;
use perception::localize::RectifiedPair;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A replayed target further than this from every recorded one of its capture is a new one.
pub const PAIR_RADIUS_M: f64 = 0.03;

#[derive(Debug, thiserror::Error)]
#[error("{path}: {why}")]
pub struct ReplayError {
    pub path: String,
    pub why: String,
}

/// What to replay with: the recorded finder unless told otherwise.
#[derive(Clone, Debug, Default)]
pub struct ReplayOptions {
    /// A method of [`perception::locate::METHODS`] for the detector's boxes.
    pub method: Option<String>,
    /// The detector's ONNX model (default: the recorded run's).
    pub model: Option<PathBuf>,
}

/// One target of a capture: recorded, replayed, or both (left camera frame, millimetres).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TargetReplay {
    pub recorded_mm: Option<[f64; 3]>,
    pub replayed_mm: Option<[f64; 3]>,
    /// The distance between the two, where both exist.
    pub difference_mm: Option<f64>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CaptureReplay {
    pub capture: u64,
    /// On the run's clock.
    pub at_s: f64,
    pub targets: Vec<TargetReplay>,
    /// Perception's error on this pair, recorded and replayed.
    pub recorded_error: Option<String>,
    pub replayed_error: Option<String>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Replay {
    pub file: String,
    pub crop: String,
    pub recorded_localizer: String,
    pub localizer: String,
    pub captures: Vec<CaptureReplay>,
    /// Of the targets found both times: how many, and their largest difference.
    pub paired: usize,
    pub max_difference_mm: Option<f64>,
    /// Targets found only by the run, or only by the replay.
    pub only_recorded: usize,
    pub only_replayed: usize,
}

fn to_mm(c: [f64; 3]) -> [f64; 3] {
    c.map(|v| v * 1e3)
}

/// Pairs `recorded` and `replayed` nearest first, one to one, within [`PAIR_RADIUS_M`].
fn pair_targets(recorded: &[TargetJson], replayed: &[[f64; 3]]) -> Vec<TargetReplay> {
    let dist = |a: &[f64; 3], b: &[f64; 3]| {
        (nalgebra::Vector3::from(*a) - nalgebra::Vector3::from(*b)).norm()
    };
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, r) in recorded.iter().enumerate() {
        for (j, n) in replayed.iter().enumerate() {
            let d = dist(&r.centre_m, n);
            if d < PAIR_RADIUS_M {
                candidates.push((d, i, j));
            }
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_r, mut used_n) = (vec![false; recorded.len()], vec![false; replayed.len()]);
    let mut out = Vec::new();
    for (d, i, j) in candidates {
        if !used_r[i] && !used_n[j] {
            used_r[i] = true;
            used_n[j] = true;
            out.push((
                i,
                TargetReplay {
                    recorded_mm: Some(to_mm(recorded[i].centre_m)),
                    replayed_mm: Some(to_mm(replayed[j])),
                    difference_mm: Some(d * 1e3),
                },
            ));
        }
    }
    out.sort_by_key(|(i, _)| *i);
    let mut out: Vec<TargetReplay> = out.into_iter().map(|(_, t)| t).collect();
    out.extend(
        recorded
            .iter()
            .zip(&used_r)
            .filter(|(_, u)| !**u)
            .map(|(r, _)| TargetReplay {
                recorded_mm: Some(to_mm(r.centre_m)),
                replayed_mm: None,
                difference_mm: None,
            }),
    );
    out.extend(
        replayed
            .iter()
            .zip(&used_n)
            .filter(|(_, u)| !**u)
            .map(|(n, _)| TargetReplay {
                recorded_mm: None,
                replayed_mm: Some(to_mm(*n)),
                difference_mm: None,
            }),
    );
    out
}

fn png(path: &Path, topic: &str, data: &[u8]) -> Result<image::RgbImage, ReplayError> {
    let image =
        foxglove::schemas::CompressedImage::decode_from(data).map_err(|why| ReplayError {
            path: path.display().to_string(),
            why: format!("{topic}: {why}"),
        })?;
    if image.format != "png" {
        return Err(ReplayError {
            path: path.display().to_string(),
            why: format!(
                "{topic}: format {:?}: only lossless (png) frames can be replayed",
                image.format
            ),
        });
    }
    image::load_from_memory_with_format(&image.data, image::ImageFormat::Png)
        .map(|i| i.to_rgb8())
        .map_err(|e| ReplayError {
            path: path.display().to_string(),
            why: format!("{topic}: {e}"),
        })
}

/// Decoding a recorded protobuf message, named for the error.
trait DecodeFrom: Sized {
    fn decode_from(data: &[u8]) -> Result<Self, String>;
}

impl<T: foxglove::Decode> DecodeFrom for T {
    fn decode_from(data: &[u8]) -> Result<Self, String> {
        T::decode(data).map_err(|e| e.to_string())
    }
}

/// Replays the recording at `path`.
pub fn run(path: &Path, opts: &ReplayOptions) -> Result<Replay, ReplayError> {
    let file = path.display().to_string();
    let err = |why: String| ReplayError {
        path: file.clone(),
        why,
    };
    let contents = read::scan(path).map_err(|e| err(read_error(e)))?;
    if let Some(damage) = &contents.damage {
        return Err(err(format!(
            "{damage} (harvester recording check {file} --repair OUT writes a complete copy)"
        )));
    }
    let perception: Vec<(u64, PerceptionMessage)> = contents
        .messages_on(topics::PERCEPTION)
        .map(|m| {
            serde_json::from_slice(&m.data)
                .map(|p| (m.log_time, p))
                .map_err(|e| err(format!("{}: {e}", topics::PERCEPTION)))
        })
        .collect::<Result<_, _>>()?;
    let lefts: Vec<_> = contents.messages_on(topics::LEFT_IMAGE).collect();
    let rights: Vec<_> = contents.messages_on(topics::RIGHT_IMAGE).collect();
    if lefts.is_empty() || perception.is_empty() {
        return Err(err(format!(
            "no camera topic ({} with {}): nothing to replay",
            topics::LEFT_IMAGE,
            topics::PERCEPTION
        )));
    }
    if lefts.len() != perception.len() || rights.len() != perception.len() {
        return Err(err(format!(
            "{} left images, {} right, {} perception messages: not one of each a capture",
            lefts.len(),
            rights.len(),
            perception.len()
        )));
    }
    let rectification = rectification(&contents).map_err(&err)?;
    let run = contents.metadata(topics::RUN_METADATA);
    let crop: Crop = perception[0]
        .1
        .crop
        .parse()
        .map_err(|e: drivers::crop::UnknownCrop| err(e.to_string()))?;
    let mut detect = recorded_config(&contents).map_err(&err)?.detect;
    detect.model = opts
        .model
        .clone()
        .or_else(|| run.and_then(|r| r.get("model")).map(PathBuf::from));
    let mut finder = Finder::with_method(&detect, crop, opts.method.as_deref()).map_err(&err)?;
    let mut captures = Vec::new();
    for (k, (at, p)) in perception.iter().enumerate() {
        let left = png(path, topics::LEFT_IMAGE, &lefts[k].data)?;
        let right = png(path, topics::RIGHT_IMAGE, &rights[k].data)?;
        let pair = RectifiedPair {
            rectification: &rectification,
            left: &left,
            right: &right,
        };
        let expected = p.expected.map(|e| Expected {
            centre: Point::new(e.centre_m[0], e.centre_m[1], e.centre_m[2]),
            radius: e.radius_m,
        });
        let (replayed, replayed_error) = match finder.find(&pair, crop, expected.as_ref()) {
            Ok(t) => (t.iter().map(|t| t.centre.coords.into()).collect(), None),
            Err(e) => (Vec::new(), Some(e)),
        };
        captures.push(CaptureReplay {
            capture: p.capture,
            at_s: *at as f64 * 1e-9,
            targets: pair_targets(&p.targets, &replayed),
            recorded_error: p.error.clone(),
            replayed_error,
        });
    }
    let all = || captures.iter().flat_map(|c| &c.targets);
    Ok(Replay {
        file,
        crop: crop.name().to_string(),
        recorded_localizer: run
            .and_then(|r| r.get("localizer").cloned())
            .unwrap_or_default(),
        localizer: finder.name(),
        paired: all().filter(|t| t.difference_mm.is_some()).count(),
        max_difference_mm: all().filter_map(|t| t.difference_mm).reduce(f64::max),
        only_recorded: all().filter(|t| t.replayed_mm.is_none()).count(),
        only_replayed: all().filter(|t| t.recorded_mm.is_none()).count(),
        captures,
    })
}

fn read_error(e: crate::recording::RecordingError) -> String {
    match e {
        crate::recording::RecordingError::Read { why, .. }
        | crate::recording::RecordingError::Write { why, .. } => why,
    }
}

/// The rectification of the recorded calibration, as the run built it.
fn rectification(c: &Contents) -> Result<Rectification, String> {
    let a = c
        .attachment(topics::CALIBRATION_ATTACHMENT)
        .ok_or_else(|| format!("no {} attachment", topics::CALIBRATION_ATTACHMENT))?;
    let text = std::str::from_utf8(&a.data)
        .map_err(|e| format!("{}: {e}", topics::CALIBRATION_ATTACHMENT))?;
    let cal: drivers::camera::StereoCalibration = serde_json::from_str(text)
        .map_err(|e| format!("{}: {e}", topics::CALIBRATION_ATTACHMENT))?;
    Ok(Rectification::new(&cal))
}

/// The recorded configuration (its detector's thresholds).
fn recorded_config(c: &Contents) -> Result<Config, String> {
    let a = c
        .attachment(topics::CONFIG_ATTACHMENT)
        .ok_or_else(|| format!("no {} attachment", topics::CONFIG_ATTACHMENT))?;
    let text =
        std::str::from_utf8(&a.data).map_err(|e| format!("{}: {e}", topics::CONFIG_ATTACHMENT))?;
    Config::parse(text, topics::CONFIG_ATTACHMENT).map_err(|e| e.to_string())
}
