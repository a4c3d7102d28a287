//! The recording's thread: encodes what the loop handed over and writes it to the MCAP file, with
//! the flushing policy of [`super::FLUSH_AFTER`].

use super::topics::{self as t};
use super::view;
use super::{CaptureRecord, Entry, LogTopic, Setup, Written};
use foxglove::{Encode, Schema};
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, Compression, WriteOptions, Writer};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Chunks are closed at this size too (the flushing closes most of them first).
const CHUNK_BYTES: u64 = 8 << 20;
/// zstd's fastest level: most bytes are PNG already, so a higher level gains little.
const ZSTD_LEVEL: u32 = 1;

/// A channel and its next sequence number.
struct Channel {
    id: u16,
    topic: &'static str,
    sequence: u32,
}

struct Channels {
    left: Channel,
    right: Channel,
    calibration: Channel,
    detections: Channel,
    perception: Channel,
    targets: Channel,
    tf: Channel,
    joints: Channel,
    tcp: Channel,
    supervisor: Channel,
    log: Channel,
    /// With a camera that has an IMU.
    imu: Option<Channel>,
}

/// The file under the MCAP writer: buffered; each flush of the writer ([`Writer::flush`], which
/// closes the chunk) hands the bytes to the OS, which is what survives `kill -9`, and asks a thread
/// of its own to put them on disk (`fdatasync`, for a power cut). The sync runs beside the writer:
/// under I/O load it can take seconds, and the recording's thread must not stall the loop's queue
/// meanwhile. A sync that fails fails the next flush.
struct Durable {
    file: BufWriter<File>,
    sync: SyncSender<()>,
    sync_failed: Arc<Mutex<Option<String>>>,
}

impl Durable {
    fn new(file: File) -> std::io::Result<Self> {
        let syncing = file.try_clone()?;
        let (sync, asked) = sync_channel::<()>(1);
        let sync_failed = Arc::new(Mutex::new(None));
        let failed = sync_failed.clone();
        std::thread::Builder::new()
            .name("recording-sync".into())
            .spawn(move || {
                while asked.recv().is_ok() {
                    if let Err(e) = syncing.sync_data()
                        && let Ok(mut f) = failed.lock()
                    {
                        f.get_or_insert(e.to_string());
                    }
                }
            })?;
        Ok(Self {
            file: BufWriter::new(file),
            sync,
            sync_failed,
        })
    }
}

impl Write for Durable {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if let Some(why) = self.sync_failed.lock().ok().and_then(|f| f.clone()) {
            return Err(std::io::Error::other(why));
        }
        self.file.flush()?;
        // A sync already asked for and not begun covers these bytes too.
        let _ = self.sync.try_send(());
        Ok(())
    }
}

impl Seek for Durable {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

pub(super) struct FileWriter {
    mcap: Writer<Durable>,
    path: PathBuf,
    channels: Channels,
    camera: super::RectifiedCamera,
    truth: Vec<[f64; 3]>,
    captures: u64,
    messages: u64,
    /// When the oldest message not yet flushed was written.
    unflushed_since: Option<Instant>,
    buffer: Vec<u8>,
    /// The live view, fed each message as it is written.
    view: Option<view::View>,
}

/// The error's own words: an I/O error says what the OS said (no space left, ...).
pub(super) fn mcap_err(e: mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => io.to_string(),
        other => other.to_string(),
    }
}

/// The header of the next message on `channel`, and its topic.
fn next_header(channel: &mut Channel, ns: u64, wall: u64) -> (MessageHeader, &'static str) {
    let header = MessageHeader {
        channel_id: channel.id,
        sequence: channel.sequence,
        log_time: ns,
        publish_time: wall,
    };
    channel.sequence = channel.sequence.wrapping_add(1);
    (header, channel.topic)
}

fn schema_of<T: Encode>() -> Result<Schema, String> {
    T::get_schema().ok_or_else(|| "a well-known type without its schema".to_string())
}

/// The file's channels as they are created, and the same channels for the live view.
struct ChannelTable<'w> {
    mcap: &'w mut Writer<Durable>,
    /// Schema ids in the file, by name.
    schemas: BTreeMap<String, u16>,
    specs: Vec<view::ChannelSpec>,
}

impl ChannelTable<'_> {
    fn add(
        &mut self,
        schema: &Schema,
        topic: &'static str,
        message_encoding: &'static str,
    ) -> Result<Channel, String> {
        let schema_id = match self.schemas.get(&schema.name) {
            Some(id) => *id,
            None => {
                let id = self
                    .mcap
                    .add_schema(&schema.name, &schema.encoding, &schema.data)
                    .map_err(mcap_err)?;
                self.schemas.insert(schema.name.clone(), id);
                id
            }
        };
        let id = self
            .mcap
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(mcap_err)?;
        self.specs.push(view::ChannelSpec {
            id,
            topic,
            message_encoding,
            schema: schema.clone(),
        });
        Ok(Channel {
            id,
            topic,
            sequence: 0,
        })
    }
}

impl FileWriter {
    /// Creates the file and writes everything known at the start, flushed to disk; starts the
    /// live view on the same channels if the setup asks for one.
    pub(super) fn create(setup: Setup) -> Result<Self, String> {
        let file = File::create(&setup.path).map_err(|e| format!("cannot create it: {e}"))?;
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(ZSTD_LEVEL)
            .chunk_size(Some(CHUNK_BYTES))
            .library(format!("harvester {}", env!("CARGO_PKG_VERSION")));
        let mut mcap =
            Writer::with_options(Durable::new(file).map_err(|e| e.to_string())?, options)
                .map_err(mcap_err)?;
        let image = schema_of::<foxglove::schemas::CompressedImage>()?;
        let calibration = schema_of::<foxglove::schemas::CameraCalibration>()?;
        let annotations = schema_of::<foxglove::schemas::ImageAnnotations>()?;
        let scene = schema_of::<foxglove::schemas::SceneUpdate>()?;
        let tf = schema_of::<foxglove::schemas::FrameTransforms>()?;
        let pose = schema_of::<foxglove::schemas::PoseInFrame>()?;
        let log = schema_of::<foxglove::schemas::Log>()?;
        let json =
            |name: &str, schema: &'static str| Schema::new(name, "jsonschema", schema.as_bytes());
        let joints = json("harvester.JointState", t::JOINT_STATE_SCHEMA);
        let perception = json("harvester.Perception", t::PERCEPTION_SCHEMA);
        let imu = json("harvester.Imu", t::IMU_SCHEMA);
        let mut table = ChannelTable {
            mcap: &mut mcap,
            schemas: BTreeMap::new(),
            specs: Vec::new(),
        };
        let channels = Channels {
            left: table.add(&image, t::LEFT_IMAGE, "protobuf")?,
            right: table.add(&image, t::RIGHT_IMAGE, "protobuf")?,
            calibration: table.add(&calibration, t::LEFT_CALIBRATION, "protobuf")?,
            detections: table.add(&annotations, t::DETECTIONS, "protobuf")?,
            perception: table.add(&perception, t::PERCEPTION, "json")?,
            targets: table.add(&scene, t::TARGETS, "protobuf")?,
            tf: table.add(&tf, t::TF, "protobuf")?,
            joints: table.add(&joints, t::JOINTS, "json")?,
            tcp: table.add(&pose, t::TCP, "protobuf")?,
            supervisor: table.add(&log, t::SUPERVISOR, "protobuf")?,
            log: table.add(&log, t::LOG, "protobuf")?,
            imu: match setup.imu {
                true => Some(table.add(&imu, t::IMU, "json")?),
                false => None,
            },
        };
        let specs = table.specs;
        let now = super::wall_ns();
        for (name, media_type, data) in &setup.attachments {
            mcap.attach(&Attachment {
                log_time: setup.origin_ns,
                create_time: now,
                name: name.clone(),
                media_type: media_type.clone(),
                data: data.as_slice().into(),
            })
            .map_err(mcap_err)?;
        }
        mcap.write_metadata(&Metadata {
            name: t::RUN_METADATA.to_string(),
            metadata: setup.run.clone(),
        })
        .map_err(mcap_err)?;
        let view = match setup.view {
            Some(bind) => Some(view::View::start(bind, specs)?),
            None => None,
        };
        let mut writer = Self {
            mcap,
            path: setup.path.clone(),
            channels,
            camera: setup.camera,
            truth: setup.truth,
            captures: 0,
            messages: 0,
            unflushed_since: None,
            buffer: Vec::new(),
            view,
        };
        writer.flush()?;
        Ok(writer)
    }

    /// Where the live view listens, if there is one.
    pub(super) fn view_addr(&self) -> Option<std::net::SocketAddr> {
        self.view.as_ref().map(view::View::addr)
    }

    /// Closes the chunk, hands the bytes to the OS and asks it to put them on disk.
    fn flush(&mut self) -> Result<(), String> {
        self.mcap.flush().map_err(mcap_err)?;
        self.unflushed_since = None;
        Ok(())
    }

    fn write(
        &mut self,
        pick: fn(&mut Channels) -> &mut Channel,
        ns: u64,
        wall: u64,
        data: &[u8],
    ) -> Result<(), String> {
        let header = next_header(pick(&mut self.channels), ns, wall);
        self.emit(header, data)
    }

    /// Writes one message whose header is made.
    fn emit(
        &mut self,
        (header, topic): (MessageHeader, &'static str),
        data: &[u8],
    ) -> Result<(), String> {
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(mcap_err)?;
        // What the durability test holds the file to: every message handed over here more than
        // a second before a kill is in the repaired file.
        tracing::trace!(
            topic,
            sequence = header.sequence,
            log_time = header.log_time,
            "handed to the writer"
        );
        self.messages += 1;
        self.unflushed_since.get_or_insert_with(Instant::now);
        if let Some(view) = &mut self.view {
            view.offer(header.channel_id, header.log_time, data);
        }
        Ok(())
    }

    fn encoded<T: Encode>(&mut self, msg: &T) -> Result<Vec<u8>, String> {
        let mut buf = std::mem::take(&mut self.buffer);
        buf.clear();
        msg.encode(&mut buf).map_err(|e| e.to_string())?;
        Ok(buf)
    }

    fn proto<T: Encode>(
        &mut self,
        pick: fn(&mut Channels) -> &mut Channel,
        ns: u64,
        wall: u64,
        msg: &T,
    ) -> Result<(), String> {
        let buf = self.encoded(msg)?;
        let result = self.write(pick, ns, wall, &buf);
        self.buffer = buf;
        result
    }

    fn json<T: serde::Serialize>(
        &mut self,
        pick: fn(&mut Channels) -> &mut Channel,
        ns: u64,
        wall: u64,
        msg: &T,
    ) -> Result<(), String> {
        let data = serde_json::to_vec(msg).map_err(|e| e.to_string())?;
        self.write(pick, ns, wall, &data)
    }

    fn capture(&mut self, ns: u64, wall: u64, c: &CaptureRecord) -> Result<(), String> {
        let index = self.captures;
        self.captures += 1;
        for (image, pick) in [
            (
                &c.left,
                (|c: &mut Channels| &mut c.left) as fn(&mut Channels) -> &mut Channel,
            ),
            (&c.right, |c: &mut Channels| &mut c.right),
        ] {
            // Encoding an image is the longest work here: what waits for it is flushed first.
            self.flush_if_due()?;
            let msg = foxglove::schemas::CompressedImage {
                timestamp: t::timestamp(ns),
                frame_id: t::CAMERA.to_string(),
                data: png(image)?.into(),
                format: "png".to_string(),
            };
            self.proto(pick, ns, wall, &msg)?;
        }
        let cal = t::rectified_calibration(ns, &self.camera);
        self.proto(|c| &mut c.calibration, ns, wall, &cal)?;
        let targets = c.found.as_deref().unwrap_or(&[]);
        let boxes = t::detections(ns, c.crop.name(), targets);
        self.proto(|c| &mut c.detections, ns, wall, &boxes)?;
        let perception = t::PerceptionMessage::of(index, c);
        self.json(|c| &mut c.perception, ns, wall, &perception)
    }

    fn entry(&mut self, entry: Entry) -> Result<(), String> {
        match entry {
            Entry::Arm(ns, wall, s) => {
                self.json(|c| &mut c.joints, ns, wall, &t::joint_state(&s))?;
                self.proto(|c| &mut c.tcp, ns, wall, &t::tcp(ns, &s))
            }
            Entry::Log(ns, wall, topic, level, text) => {
                let (pick, name): (fn(&mut Channels) -> &mut Channel, _) = match topic {
                    LogTopic::Log => (|c| &mut c.log, "runner"),
                    LogTopic::Supervisor => (|c| &mut c.supervisor, "supervisor"),
                };
                self.proto(pick, ns, wall, &t::log(ns, level, name, &text))
            }
            Entry::Capture(ns, wall, c) => self.capture(ns, wall, &c),
            Entry::Transforms {
                ns,
                wall,
                flange,
                camera_to_base,
                eye_in_hand,
            } => {
                let tf = t::capture_transforms(ns, &flange, &camera_to_base, eye_in_hand);
                self.proto(|c| &mut c.tf, ns, wall, &tf)
            }
            Entry::Attempt(ns, wall, a) => {
                let truth = crate::report::nearest_truth(&self.truth, a.estimate);
                self.proto(|c| &mut c.targets, ns, wall, &t::target(ns, &a, truth))?;
                self.proto(|c| &mut c.tf, ns, wall, &t::target_transform(ns, &a))
            }
            Entry::Imu(wall, samples) => {
                // Taken out while it is written on, then put back.
                let mut channel = self
                    .channels
                    .imu
                    .take()
                    .ok_or("IMU samples for a recording set up without /imu")?;
                let written = samples.iter().try_for_each(|(ns, s)| {
                    let data =
                        serde_json::to_vec(&t::ImuMessage::of(s)).map_err(|e| e.to_string())?;
                    self.emit(next_header(&mut channel, *ns, wall), &data)
                });
                self.channels.imu = Some(channel);
                written
            }
            Entry::Flush => self.flush(),
            Entry::Finish(_) => unreachable!("handled by run"),
        }
    }

    /// Writes entries until the last one, flushing by age; a failure ends the recording and is
    /// kept in `failure` for the runner.
    pub(super) fn run(
        mut self,
        rx: Receiver<Entry>,
        failure: &Arc<Mutex<Option<String>>>,
    ) -> Result<Written, String> {
        let result = self.drain(&rx);
        if let Err(e) = &result
            && let Ok(mut f) = failure.lock()
        {
            f.get_or_insert_with(|| e.clone());
        }
        // Senders that wait on a full queue are released as the receiver goes.
        drop(rx);
        result
    }

    fn drain(&mut self, rx: &Receiver<Entry>) -> Result<Written, String> {
        loop {
            let wait = self
                .unflushed_since
                .map_or(super::FLUSH_AFTER * 4, |since| {
                    super::FLUSH_AFTER.saturating_sub(since.elapsed())
                });
            let entry = match rx.recv_timeout(wait) {
                Ok(Entry::Finish(report)) => return self.finish(report),
                Ok(entry) => Some(entry),
                Err(RecvTimeoutError::Timeout) => None,
                // Every handle is gone without a finish (the run failed): close the file properly.
                Err(RecvTimeoutError::Disconnected) => return self.finish(None),
            };
            if let Some(entry) = entry {
                self.entry(entry)?;
            }
            self.flush_if_due()?;
        }
    }

    /// Flushes once the oldest message not flushed is [`super::FLUSH_AFTER`] old.
    fn flush_if_due(&mut self) -> Result<(), String> {
        if self
            .unflushed_since
            .is_some_and(|s| s.elapsed() >= super::FLUSH_AFTER)
        {
            self.flush()?;
        }
        Ok(())
    }

    fn finish(&mut self, report: Option<String>) -> Result<Written, String> {
        if let Some(view) = &mut self.view {
            view.stop();
        }
        if let Some(json) = report {
            self.mcap
                .write_metadata(&Metadata {
                    name: t::REPORT_METADATA.to_string(),
                    metadata: BTreeMap::from([("json".to_string(), json)]),
                })
                .map_err(mcap_err)?;
        }
        // The summary section and the footer, then the file's own flush (its sync is not waited
        // for: the bytes are the OS's, which is what outlives this process).
        self.mcap.finish().map_err(mcap_err)?;
        Ok(Written {
            path: self.path.clone(),
            messages: self.messages,
            bytes: std::fs::metadata(&self.path).map_or(0, |m| m.len()),
        })
    }
}

/// The image as PNG: lossless, so a replay sees the pixels perception saw (fdeflate's fast mode).
fn png(image: &image::RgbImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(image.as_raw().len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| format!("PNG: {e}"))?;
    Ok(out)
}
