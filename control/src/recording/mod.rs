//! Every run recorded to an MCAP file that Foxglove opens as it is (issue 17).
//!
//! The file is written with the `mcap` crate, chunked and zstd-compressed, and every message uses
//! one of Foxglove's well-known schemas in protobuf ([`foxglove::schemas`], whose file descriptors
//! are written into the file as the schema records, so any MCAP reader with protobuf support
//! decodes them with no plugin). Where Foxglove has no schema the message is JSON with a JSON
//! schema. The topics are listed in [`topics`].
//!
//! **One clock.** Every message is stamped with the runner's clock ([`crate::runner::Pacing`]):
//! simulated seconds in `harvester sim` (from 0, so a recording of a seed is the same file each
//! time but for the publish times), host seconds in `harvester run` (offset to UNIX time). The
//! publish time of each message is the host's wall clock when the controller handed it over, which
//! is what the durability check measures against.
//!
//! **Off the loop.** The runner and the capture only hand over what they already hold (an arm
//! state, the rectified pair and its targets) through a bounded queue ([`Recorder`]); encoding the
//! images, the protobuf messages and the chunks' compression happen on the recording's own thread.
//! A full queue makes the sender wait rather than drop a message: a recording that silently loses
//! messages is worse than a loop that waits a few milliseconds, and the queue holds
//! [`QUEUE_LEN`] messages (a dozen captures) before it does.
//!
//! **Durability.** The thread closes the open chunk and hands it to the OS
//! ([`mcap::Writer::flush`]; `fdatasync` follows on a thread of its own, so that a slow disk does
//! not stall the queue) once its oldest unflushed message is [`FLUSH_AFTER`] old, and at once after
//! every target's story ends ([`Recorder::flush`]), so `kill -9` loses less than a second;
//! [`read::scan`] reads such a file without its footer and [`read::repair`] writes a complete
//! copy. A write that fails (disk full, the folder gone) stops the thread and is reported by
//! [`Recorder::failure`], which the runner turns into a stop: the run never goes on unrecorded.
//!
//! **Live.** With a view ([`Setup::view`], `--view`), the thread also offers each message it
//! writes to a Foxglove WebSocket server on the same channels ([`view`]): one stream for the file
//! and the viewer, and a viewer that falls behind loses its own messages, never the file's nor
//! the loop's time.
//!
//! **Images are PNG, not JPEG** (`CompressedImage.format = "png"`, which Foxglove shows like a
//! JPEG). The recording is also the input of `harvester replay`, which must give the recorded
//! targets again to 1e-6 mm: perception on a JPEG-decoded frame differs from perception on the
//! frame the run saw, so a lossy image could not be replayed to that bound without running
//! perception twice at record time. The rectified pair is recorded (the one perception ran on,
//! with the detector's boxes in its coordinates), with the rectified camera model
//! (`CameraCalibration` with the rectified P) and the full stereo calibration as an attachment, from
//! which the replay rebuilds the same rectification.

pub mod read;
pub mod summary;
pub mod topics;
pub mod view;
mod writer;

use crate::remeasure::Expected;
use drivers::arm::ArmState;
use drivers::camera::StereoCalibration;
use drivers::camera::zed2::imu::ImuSample;
use drivers::crop::Crop;
use image::RgbImage;
use nalgebra::{Isometry3, Matrix3};
use perception::Target3d;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// A chunk is closed and flushed once its oldest message is this old (wall time).
pub const FLUSH_AFTER: Duration = Duration::from_millis(500);
/// Messages the queue to the recording's thread holds before a sender waits.
pub const QUEUE_LEN: usize = 512;

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("recording {path}: {why}")]
    Write { path: String, why: String },
    #[error("{path}: {why}")]
    Read { path: String, why: String },
}

/// How much a log message matters (Foxglove's `Log.level`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Debug,
    Info,
    Warning,
    Error,
}

/// Where a log message goes: the run's story, or the safety side of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogTopic {
    /// `/log`: phase changes, commands (a retry is a command again), captures, tool results.
    Log,
    /// `/supervisor`: refusals, faults, stops and skipped targets, each with its reason.
    Supervisor,
}

/// One capture as perception saw it: the rectified pair and what was found in it.
pub struct CaptureRecord {
    /// The runner's clock when the capture was asked for.
    pub t: f64,
    pub crop: Crop,
    /// Where a second look expected its target.
    pub expected: Option<Expected>,
    pub left: RgbImage,
    pub right: RgbImage,
    /// The targets, left camera frame, or why perception failed.
    pub found: Result<Vec<Target3d>, String>,
    pub flange: Isometry3<f64>,
}

/// One target's story as the report counts it, base frame.
#[derive(Clone, Debug)]
pub struct AttemptRecord {
    pub t: f64,
    /// The attempt's index in the run (the report's order).
    pub index: usize,
    pub estimate: [f64; 3],
    /// Of the estimate, m²; `None` for a target skipped before it was planned.
    pub covariance: Option<Matrix3<f64>>,
    pub radius: Option<f64>,
    /// `picked`, `missed: ...` or `skipped: ...`.
    pub outcome: String,
    pub cycle_s: Option<f64>,
}

/// What a recording is of, fixed at its start.
pub struct Setup {
    pub path: PathBuf,
    /// UNIX nanoseconds of the runner clock's zero: 0 for simulated time.
    pub origin_ns: u64,
    /// The rectified left camera the images are of.
    pub camera: RectifiedCamera,
    /// Files written into the recording: name, media type, bytes (the configuration, the arm
    /// model, the calibration).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// The run's description (`run` metadata record): crop, seed, localiser, mode, ...
    pub run: BTreeMap<String, String>,
    /// True target centres, base frame, metres, where they are known (the simulator).
    pub truth: Vec<[f64; 3]>,
    /// The arm's state is recorded at most once this often (the controller's state period: a loop
    /// that reads faster than the controller streams records no more than it streams).
    pub arm_period_s: f64,
    /// Serve the recording live on this address too ([`view`]).
    pub view: Option<std::net::SocketAddr>,
    /// The camera has an IMU: the recording has `/imu` ([`Recorder::imu`]).
    pub imu: bool,
}

impl Setup {
    /// The setup of a run's recording: the configuration as read, the arm model and the stereo
    /// calibration as attachments; `run` describes it (the command line's overrides included).
    pub fn for_run(
        path: PathBuf,
        origin_ns: u64,
        cfg: &crate::config::Config,
        (model, arm_period_s): (&drivers::arm::ArmModel, f64),
        (calibration, rectification): (&StereoCalibration, &perception::Rectification),
        run: BTreeMap<String, String>,
    ) -> Self {
        let toml = "application/toml".to_string();
        let mut attachments = vec![(
            topics::CONFIG_ATTACHMENT.to_string(),
            toml.clone(),
            cfg.text.clone().into_bytes(),
        )];
        if let Ok(text) = model.to_toml() {
            attachments.push((
                topics::ARM_MODEL_ATTACHMENT.to_string(),
                toml,
                text.into_bytes(),
            ));
        }
        // JSON of the calibration's own fields, every digit kept: a replay rebuilds the very same
        // rectification (a calibration file's reader re-orthonormalises R).
        attachments.push((
            topics::CALIBRATION_ATTACHMENT.to_string(),
            "application/json".to_string(),
            serde_json::to_vec_pretty(calibration).unwrap_or_default(),
        ));
        Self {
            path,
            origin_ns,
            camera: RectifiedCamera::of(rectification),
            attachments,
            run,
            truth: Vec::new(),
            arm_period_s,
            view: None,
            imu: false,
        }
    }
}

/// The rectified left camera (OpenCV's P1 and the image size): what `/camera/left/calibration`
/// says of each left image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RectifiedCamera {
    pub p: nalgebra::Matrix3x4<f64>,
    pub width: u32,
    pub height: u32,
}

impl RectifiedCamera {
    pub fn of(r: &perception::Rectification) -> Self {
        Self {
            p: r.p1,
            width: r.width,
            height: r.height,
        }
    }
}

pub(crate) enum Entry {
    Arm(u64, u64, Box<ArmState>),
    Log(u64, u64, LogTopic, Level, String),
    Capture(u64, u64, Box<CaptureRecord>),
    Transforms {
        ns: u64,
        wall: u64,
        flange: Isometry3<f64>,
        camera_to_base: Isometry3<f64>,
        eye_in_hand: bool,
    },
    Attempt(u64, u64, Box<AttemptRecord>),
    /// IMU samples handed over together (wall time), each with its own stamp.
    Imu(u64, Vec<(u64, ImuSample)>),
    Flush,
    /// The last entry: the report as metadata, then the summary section.
    Finish(Option<String>),
}

/// What a finished recording holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Written {
    pub path: PathBuf,
    pub messages: u64,
    pub bytes: u64,
}

/// The runner's and the capture's handle on a recording: cheap to clone, never blocks for long.
#[derive(Clone)]
pub struct Recorder {
    tx: SyncSender<Entry>,
    failure: Arc<Mutex<Option<String>>>,
    origin_ns: u64,
    arm_period_ns: u64,
    /// The stamp of the last arm state recorded, plus one (0: none yet).
    last_arm_ns: Arc<AtomicU64>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").finish_non_exhaustive()
    }
}

/// Nanoseconds of the host's wall clock since the UNIX epoch.
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl Recorder {
    /// Why the recording stopped, if it has: the run must stop too.
    pub fn failure(&self) -> Option<String> {
        self.failure.lock().map_or(None, |f| f.clone())
    }

    fn stamp(&self, t: f64) -> u64 {
        let t = if t.is_finite() { t.max(0.0) } else { 0.0 };
        self.origin_ns.saturating_add((t * 1e9).round() as u64)
    }

    fn send(&self, entry: Entry) {
        // A full queue waits; a thread that has gone has said why in `failure`.
        let entry = match self.tx.try_send(entry) {
            Ok(()) => return,
            Err(TrySendError::Full(e)) => e,
            Err(TrySendError::Disconnected(_)) => return self.gone(),
        };
        if self.tx.send(entry).is_err() {
            self.gone();
        }
    }

    fn gone(&self) {
        if let Ok(mut f) = self.failure.lock() {
            f.get_or_insert_with(|| "the recording's thread has stopped".into());
        }
    }

    /// A recorder whose entries go nowhere, and the failure it reports, for the runner's tests.
    #[cfg(test)]
    pub(crate) fn detached() -> (Self, Arc<Mutex<Option<String>>>) {
        let (tx, rx) = sync_channel(QUEUE_LEN);
        std::thread::spawn(move || while rx.recv().is_ok() {});
        let failure = Arc::new(Mutex::new(None));
        let recorder = Recorder {
            tx,
            failure: failure.clone(),
            origin_ns: 0,
            arm_period_ns: 0,
            last_arm_ns: Arc::new(AtomicU64::new(0)),
        };
        (recorder, failure)
    }

    /// An arm state read by the loop at `t`, if a state period has passed since the last one.
    pub fn arm(&self, t: f64, state: &ArmState) {
        let ns = self.stamp(t);
        let last = self.last_arm_ns.load(Ordering::Relaxed);
        if last != 0 && ns < (last - 1).saturating_add(self.arm_period_ns) {
            return;
        }
        self.last_arm_ns.store(ns + 1, Ordering::Relaxed);
        self.send(Entry::Arm(ns, wall_ns(), Box::new(state.clone())));
    }

    /// IMU samples, each at its time on the runner's clock, handed over as one entry (a batch,
    /// not 400 entries a second, so that they do not crowd the loop's messages out of the queue).
    pub fn imu(&self, samples: &[(f64, ImuSample)]) {
        if samples.is_empty() {
            return;
        }
        let stamped = samples.iter().map(|(t, s)| (self.stamp(*t), *s)).collect();
        self.send(Entry::Imu(wall_ns(), stamped));
    }

    pub fn log(&self, t: f64, topic: LogTopic, level: Level, text: impl Into<String>) {
        self.send(Entry::Log(
            self.stamp(t),
            wall_ns(),
            topic,
            level,
            text.into(),
        ));
    }

    /// A capture: its images are encoded on the recording's thread.
    pub fn capture(&self, record: CaptureRecord) {
        self.send(Entry::Capture(
            self.stamp(record.t),
            wall_ns(),
            Box::new(record),
        ));
    }

    /// Where the flange and the camera were at a capture.
    pub fn transforms(
        &self,
        t: f64,
        flange: &Isometry3<f64>,
        camera_to_base: &Isometry3<f64>,
        eye_in_hand: bool,
    ) {
        self.send(Entry::Transforms {
            ns: self.stamp(t),
            wall: wall_ns(),
            flange: *flange,
            camera_to_base: *camera_to_base,
            eye_in_hand,
        });
    }

    pub fn attempt(&self, record: AttemptRecord) {
        self.send(Entry::Attempt(
            self.stamp(record.t),
            wall_ns(),
            Box::new(record),
        ));
    }

    /// Closes the open chunk and flushes the file now (after every target's story).
    pub fn flush(&self) {
        self.send(Entry::Flush);
    }
}

/// A recording being written: its thread, and the handle to give the runner.
pub struct Recording {
    recorder: Recorder,
    thread: Option<std::thread::JoinHandle<Result<Written, String>>>,
    path: PathBuf,
    view: Option<std::net::SocketAddr>,
}

impl Recording {
    /// Creates the file and writes its header, schemas, channels, attachments and the run's
    /// description, flushed to disk before this returns: a folder that cannot be written, or a full
    /// disk, is an error here, before anything moves.
    pub fn start(setup: Setup) -> Result<Self, RecordingError> {
        let path = setup.path.clone();
        let err = |why: String| RecordingError::Write {
            path: path.display().to_string(),
            why,
        };
        let origin_ns = setup.origin_ns;
        let arm_period_ns = (setup.arm_period_s.max(0.0) * 1e9) as u64;
        let file = writer::FileWriter::create(setup).map_err(err)?;
        let view = file.view_addr();
        let failure = Arc::new(Mutex::new(None));
        let (tx, rx) = sync_channel(QUEUE_LEN);
        let thread = {
            let failure = failure.clone();
            std::thread::Builder::new()
                .name("recording".into())
                .spawn(move || file.run(rx, &failure))
                .map_err(|e| err(format!("cannot start its thread: {e}")))?
        };
        Ok(Self {
            recorder: Recorder {
                tx,
                failure,
                origin_ns,
                arm_period_ns,
                last_arm_ns: Arc::new(AtomicU64::new(0)),
            },
            thread: Some(thread),
            path,
            view,
        })
    }

    /// Where the live view listens (the port the OS chose for a bind to port 0), if it does.
    pub fn view_addr(&self) -> Option<std::net::SocketAddr> {
        self.view
    }

    pub fn recorder(&self) -> Recorder {
        self.recorder.clone()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the report as the `report` metadata record, the summary section and the footer.
    pub fn finish(mut self, report_json: Option<String>) -> Result<Written, RecordingError> {
        self.recorder.send(Entry::Finish(report_json));
        self.join()
    }

    fn join(&mut self) -> Result<Written, RecordingError> {
        let thread = self.thread.take().expect("joined once");
        let result = thread
            .join()
            .unwrap_or_else(|_| Err("the recording's thread panicked".into()));
        result.map_err(|why| RecordingError::Write {
            path: self.path.display().to_string(),
            why,
        })
    }
}

impl Drop for Recording {
    /// A run that ended in an error still closes its file: the summary, the footer.
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.recorder.send(Entry::Finish(None));
            let _ = self.join();
        }
    }
}

/// The default recording of a run: `runs/<UTC timestamp>-<crop>.mcap`, from the working directory.
pub fn default_path(crop: &str) -> PathBuf {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from("runs").join(format!("{}-{crop}.mcap", utc_stamp(secs)))
}

/// `YYYYmmddTHHMMSSZ` of UNIX seconds (the civil-from-days algorithm of H. Hinnant's date library).
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let rem = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Where a run records: a file, or nowhere (`--no-record`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum Destination {
    /// `runs/<UTC timestamp>-<crop>.mcap`.
    #[default]
    Default,
    File(PathBuf),
    Off,
}

impl Destination {
    /// The file for a run of `crop`, its folder created (a folder that cannot be is the
    /// recording's error); `None` when not recording.
    pub fn resolve(&self, crop: &str) -> Result<Option<PathBuf>, RecordingError> {
        let path = match self {
            Destination::Off => return Ok(None),
            Destination::File(p) => p.clone(),
            Destination::Default => default_path(crop),
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| RecordingError::Write {
                path: path.display().to_string(),
                why: format!("cannot create its folder {}: {e}", dir.display()),
            })?;
        }
        Ok(Some(path))
    }
}

#[cfg(test)]
mod tests;
