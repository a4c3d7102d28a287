//! The topics of a recording and the conversion of the controller's values into their messages
//! (pure functions; the writer only encodes what these build).
//!
//! | topic | schema | when |
//! | --- | --- | --- |
//! | `/camera/left/image`, `/camera/right/image` | `foxglove.CompressedImage` (PNG) | each capture whose pair arrived |
//! | `/camera/left/calibration` | `foxglove.CameraCalibration` (rectified: K from P, no distortion) | with each left image |
//! | `/detections` | `foxglove.ImageAnnotations` (each target's box, class and confidence) | with each left image |
//! | `/perception` | JSON `harvester.Perception` (the request and the targets, left camera frame, full precision) | with each left image: what `harvester replay` compares against |
//! | `/targets` | `foxglove.SceneUpdate` (one entity a target: estimate, 2-sigma ellipsoid, true centre where known) | each target's story's end |
//! | `/tf` | `foxglove.FrameTransforms` (base -> flange -> camera at each capture; base -> target) | each capture, each target |
//! | `/arm/joints` | JSON `harvester.JointState` (positions, velocities, motion status, flags) | each state the loop reads |
//! | `/arm/tcp` | `foxglove.PoseInFrame` (base frame) | each state the loop reads |
//! | `/supervisor`, `/log` | `foxglove.Log` | each refusal, stop, fault, skip; each phase change, command, capture |
//! | `/imu` | JSON `harvester.Imu` (accelerometer, gyroscope, temperature, magnetometer when new, frame-sync count) | each sample of a camera with an IMU (a ZED 2: about 400 Hz); the channel exists only then |
//!
//! Foxglove has a `JointStates` schema in recent releases, but no place for the motion status or
//! the controller's flags, which are what an engineer looks for in a run that went wrong: hence
//! the JSON schema, as the issue asks. Foxglove has no IMU schema at all (ROS's `sensor_msgs/Imu`
//! is not one of its well-known types), so `/imu` is JSON too ([`IMU_SCHEMA`]): SI units, stamped
//! on the run's clock at the sample's arrival on the frames' clock (the driver's host time of the
//! sample), with the MCU's own time beside it.

use super::{AttemptRecord, CaptureRecord, Level};
use drivers::arm::{ArmState, MotionStatus};
use drivers::camera::zed2::imu::ImuSample;
use foxglove::schemas::{
    CameraCalibration, Color, FrameTransform, FrameTransforms, ImageAnnotations, KeyValuePair, Log,
    Point2, PointsAnnotation, Pose, PoseInFrame, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, TextAnnotation, Timestamp, Vector3 as FgVector3, log, points_annotation,
};
use nalgebra::{Isometry3, Matrix3, SymmetricEigen, UnitQuaternion};
use perception::Target3d;
use serde::{Deserialize, Serialize};

pub const LEFT_IMAGE: &str = "/camera/left/image";
pub const RIGHT_IMAGE: &str = "/camera/right/image";
pub const LEFT_CALIBRATION: &str = "/camera/left/calibration";
pub const DETECTIONS: &str = "/detections";
pub const PERCEPTION: &str = "/perception";
pub const TARGETS: &str = "/targets";
pub const TF: &str = "/tf";
pub const JOINTS: &str = "/arm/joints";
pub const TCP: &str = "/arm/tcp";
pub const SUPERVISOR: &str = "/supervisor";
pub const LOG: &str = "/log";
pub const IMU: &str = "/imu";

/// Frame names in `/tf` and the messages' `frame_id`.
pub const BASE: &str = "base";
pub const FLANGE: &str = "flange";
pub const CAMERA: &str = "camera";

/// The attachment names: the configuration as read, the arm model (an arm model file), the stereo
/// calibration (JSON of [`drivers::camera::StereoCalibration`], exact).
pub const CONFIG_ATTACHMENT: &str = "config.toml";
pub const ARM_MODEL_ATTACHMENT: &str = "arm_model.toml";
pub const CALIBRATION_ATTACHMENT: &str = "calibration.json";
/// Metadata records: the run's description at the start, its report at the end (`json` key).
pub const RUN_METADATA: &str = "run";
pub const REPORT_METADATA: &str = "report";

/// The JSON schema of `/arm/joints`.
pub const JOINT_STATE_SCHEMA: &str = r#"{"title":"harvester.JointState","type":"object","properties":{"controller_stamp_s":{"type":"number"},"positions_rad":{"type":"array","items":{"type":"number"}},"velocities_rad_s":{"type":"array","items":{"type":"number"}},"motion":{"type":"string","enum":["idle","moving","settled","stopped"]},"fault":{"type":["integer","null"]},"estop":{"type":"boolean"},"protective_stop":{"type":"boolean"},"enabled":{"type":"boolean"},"homed":{"type":"boolean"}}}"#;

/// The JSON schema of `/imu`: one sample of the camera's inertial unit. `accel_m_s2` is the
/// specific force (gravity included) and `gyro_rad_s` the angular velocity, both on the camera's
/// IMU axes; `magnetic_t` is there only with a new magnetometer reading; `frame_sync` is the
/// video frame count of a sample taken at a frame's start.
pub const IMU_SCHEMA: &str = r#"{"title":"harvester.Imu","type":"object","properties":{"mcu_ns":{"type":"integer","description":"MCU time, ns since it started"},"accel_m_s2":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"gyro_rad_s":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"temperature_c":{"type":"number"},"magnetic_t":{"type":["array","null"],"items":{"type":"number"},"minItems":3,"maxItems":3},"frame_sync":{"type":["integer","null"]}},"required":["mcu_ns","accel_m_s2","gyro_rad_s","temperature_c","magnetic_t","frame_sync"]}"#;

/// One `/imu` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImuMessage {
    pub mcu_ns: u64,
    pub accel_m_s2: [f64; 3],
    pub gyro_rad_s: [f64; 3],
    pub temperature_c: f64,
    pub magnetic_t: Option<[f64; 3]>,
    pub frame_sync: Option<u32>,
}

impl ImuMessage {
    pub fn of(s: &ImuSample) -> Self {
        Self {
            mcu_ns: s.mcu_ns,
            accel_m_s2: s.accel,
            gyro_rad_s: s.gyro,
            temperature_c: s.imu_temperature_c,
            magnetic_t: s.magnetic,
            frame_sync: s.frame_sync,
        }
    }
}

/// The JSON schema of `/perception`.
pub const PERCEPTION_SCHEMA: &str = r#"{"title":"harvester.Perception","type":"object","properties":{"capture":{"type":"integer"},"crop":{"type":"string"},"expected":{"type":["object","null"]},"flange":{"type":"object"},"targets":{"type":"array"},"error":{"type":["string","null"]}}}"#;

/// `/arm/joints`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointStateMessage {
    pub controller_stamp_s: f64,
    pub positions_rad: Vec<f64>,
    pub velocities_rad_s: Vec<f64>,
    pub motion: String,
    pub fault: Option<u16>,
    pub estop: bool,
    pub protective_stop: bool,
    pub enabled: bool,
    pub homed: bool,
}

/// A pose as JSON: translation in metres and a unit quaternion (x, y, z, w).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseJson {
    pub translation_m: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

impl PoseJson {
    pub fn of(iso: &Isometry3<f64>) -> Self {
        let q = iso.rotation.quaternion();
        Self {
            translation_m: iso.translation.vector.into(),
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }
}

/// Where a second look expected its target, left camera frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpectedJson {
    pub centre_m: [f64; 3],
    pub radius_m: f64,
}

/// A target as perception gave it, left camera frame, every digit kept.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetJson {
    pub centre_m: [f64; 3],
    /// Row-major, m².
    pub covariance_m2: [f64; 9],
    pub radius_m: f64,
    pub confidence: f64,
    pub method: String,
    pub points: usize,
    /// Rectified left image: x0, y0, x1, y1 (pixels, inclusive).
    pub bbox: [u32; 4],
}

impl TargetJson {
    pub fn of(t: &Target3d) -> Self {
        let c = &t.covariance;
        Self {
            centre_m: t.centre.coords.into(),
            covariance_m2: std::array::from_fn(|i| c[(i / 3, i % 3)]),
            radius_m: t.radius,
            confidence: t.confidence,
            method: t.method.to_string(),
            points: t.points,
            bbox: t.bbox,
        }
    }
}

/// `/perception`: one capture's request and result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerceptionMessage {
    /// The capture's index in the run, from 0; its images carry the same log time.
    pub capture: u64,
    pub crop: String,
    pub expected: Option<ExpectedJson>,
    pub flange: PoseJson,
    pub targets: Vec<TargetJson>,
    /// Why perception failed on this pair, if it did.
    pub error: Option<String>,
}

impl PerceptionMessage {
    pub fn of(capture: u64, c: &CaptureRecord) -> Self {
        let (targets, error) = match &c.found {
            Ok(t) => (t.iter().map(TargetJson::of).collect(), None),
            Err(e) => (Vec::new(), Some(e.clone())),
        };
        Self {
            capture,
            crop: c.crop.name().to_string(),
            expected: c.expected.as_ref().map(|e| ExpectedJson {
                centre_m: e.centre.coords().into(),
                radius_m: e.radius,
            }),
            flange: PoseJson::of(&c.flange),
            targets,
            error,
        }
    }
}

pub fn timestamp(ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Some(Timestamp::new(sec, (ns % 1_000_000_000) as u32))
}

fn vector(v: &nalgebra::Vector3<f64>) -> Option<FgVector3> {
    Some(FgVector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    })
}

fn quaternion(q: &UnitQuaternion<f64>) -> Option<Quaternion> {
    Some(Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    })
}

fn pose(iso: &Isometry3<f64>) -> Option<Pose> {
    Some(Pose {
        position: vector(&iso.translation.vector),
        orientation: quaternion(&iso.rotation),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn kv(key: &str, value: impl ToString) -> KeyValuePair {
    KeyValuePair {
        key: key.to_string(),
        value: value.to_string(),
    }
}

pub fn joint_state(s: &ArmState) -> JointStateMessage {
    JointStateMessage {
        controller_stamp_s: s.stamp_s,
        positions_rad: s.joints.to_vec(),
        velocities_rad_s: s.joint_velocities.to_vec(),
        motion: match s.motion {
            MotionStatus::Idle => "idle",
            MotionStatus::Moving => "moving",
            MotionStatus::Settled => "settled",
            MotionStatus::Stopped => "stopped",
        }
        .to_string(),
        fault: s.fault,
        estop: s.estop,
        protective_stop: s.protective_stop,
        enabled: s.enabled,
        homed: s.homed,
    }
}

pub fn tcp(ns: u64, s: &ArmState) -> PoseInFrame {
    PoseInFrame {
        timestamp: timestamp(ns),
        frame_id: BASE.to_string(),
        pose: pose(&s.tcp),
    }
}

pub fn log(ns: u64, level: Level, name: &str, text: &str) -> Log {
    Log {
        timestamp: timestamp(ns),
        level: match level {
            Level::Debug => log::Level::Debug,
            Level::Info => log::Level::Info,
            Level::Warning => log::Level::Warning,
            Level::Error => log::Level::Error,
        } as i32,
        message: text.to_string(),
        name: name.to_string(),
        file: String::new(),
        line: 0,
    }
}

/// The rectified left camera: what its images are, so Foxglove projects the 3D scene onto them.
pub fn rectified_calibration(ns: u64, rect: &super::RectifiedCamera) -> CameraCalibration {
    let p = &rect.p;
    CameraCalibration {
        timestamp: timestamp(ns),
        frame_id: CAMERA.to_string(),
        width: rect.width,
        height: rect.height,
        distortion_model: "plumb_bob".to_string(),
        d: vec![0.0; 5],
        k: vec![
            p[(0, 0)],
            p[(0, 1)],
            p[(0, 2)],
            p[(1, 0)],
            p[(1, 1)],
            p[(1, 2)],
            0.0,
            0.0,
            1.0,
        ],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: (0..12).map(|i| p[(i / 4, i % 4)]).collect(),
    }
}

/// Each target's box on the left image with its class and confidence.
pub fn detections(ns: u64, crop: &str, targets: &[Target3d]) -> ImageAnnotations {
    let outline = color(1.0, 0.55, 0.0, 1.0);
    let points = targets
        .iter()
        .map(|t| {
            let [x0, y0, x1, y1] = t.bbox.map(f64::from);
            PointsAnnotation {
                timestamp: timestamp(ns),
                r#type: points_annotation::Type::LineLoop as i32,
                points: [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
                    .into_iter()
                    .map(|(x, y)| Point2 { x, y })
                    .collect(),
                outline_color: outline,
                outline_colors: Vec::new(),
                fill_color: None,
                thickness: 2.0,
                metadata: Vec::new(),
            }
        })
        .collect();
    let texts = targets
        .iter()
        .map(|t| TextAnnotation {
            timestamp: timestamp(ns),
            position: Some(Point2 {
                x: f64::from(t.bbox[0]),
                y: f64::from(t.bbox[1]),
            }),
            text: format!("{crop} {:.2}", t.confidence),
            font_size: 14.0,
            text_color: color(1.0, 1.0, 1.0, 1.0),
            background_color: color(0.0, 0.0, 0.0, 0.6),
            metadata: Vec::new(),
        })
        .collect();
    ImageAnnotations {
        timestamp: timestamp(ns),
        circles: Vec::new(),
        points,
        texts,
        metadata: Vec::new(),
    }
}

/// The 2-sigma ellipsoid of a covariance: its axes' full lengths (4 sigma each) and orientation.
pub fn ellipsoid(cov: &Matrix3<f64>) -> ([f64; 3], UnitQuaternion<f64>) {
    let eig = SymmetricEigen::new(*cov);
    let mut axes = eig.eigenvectors;
    if axes.determinant() < 0.0 {
        axes.set_column(2, &(-axes.column(2)));
    }
    let rot = nalgebra::Rotation3::from_matrix_unchecked(axes);
    let len = eig.eigenvalues.map(|l| 4.0 * l.max(0.0).sqrt());
    (
        [len.x, len.y, len.z],
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// The entity id of attempt `index` on `/targets` (and its frame on `/tf`).
pub fn target_id(index: usize) -> String {
    format!("target/{index}")
}

/// One target: a sphere at the estimate (orange), its 2-sigma ellipsoid (translucent blue) and the
/// true centre where it is known (green).
pub fn target(ns: u64, a: &AttemptRecord, truth: Option<[f64; 3]>) -> SceneUpdate {
    let at = nalgebra::Vector3::from(a.estimate);
    let place = |v: &nalgebra::Vector3<f64>, q: UnitQuaternion<f64>| Pose {
        position: vector(v),
        orientation: quaternion(&q),
    };
    let sphere = |centre: &nalgebra::Vector3<f64>, d: f64, c| SpherePrimitive {
        pose: Some(place(centre, UnitQuaternion::identity())),
        size: Some(FgVector3 { x: d, y: d, z: d }),
        color: c,
    };
    let mut spheres = vec![sphere(
        &at,
        2.0 * a.radius.unwrap_or(0.01),
        color(1.0, 0.45, 0.0, 0.8),
    )];
    if let Some(cov) = &a.covariance {
        let (len, q) = ellipsoid(cov);
        spheres.push(SpherePrimitive {
            pose: Some(place(&at, q)),
            size: Some(FgVector3 {
                x: len[0],
                y: len[1],
                z: len[2],
            }),
            color: color(0.2, 0.5, 1.0, 0.35),
        });
    }
    let mut metadata = vec![kv("outcome", &a.outcome)];
    if let Some(c) = a.cycle_s {
        metadata.push(kv("cycle_s", c));
    }
    if let Some(t) = truth {
        spheres.push(sphere(
            &nalgebra::Vector3::from(t),
            0.008,
            color(0.1, 0.9, 0.2, 1.0),
        ));
        let error = (nalgebra::Vector3::from(t) - at).norm() * 1e3;
        metadata.push(kv("error_mm", format!("{error:.3}")));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: timestamp(ns),
            frame_id: BASE.to_string(),
            id: target_id(a.index),
            lifetime: None,
            frame_locked: false,
            metadata,
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres,
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }],
    }
}

fn frame_transform(ns: u64, parent: &str, child: &str, iso: &Isometry3<f64>) -> FrameTransform {
    FrameTransform {
        timestamp: timestamp(ns),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: vector(&iso.translation.vector),
        rotation: quaternion(&iso.rotation),
    }
}

/// base -> flange -> camera (eye-in-hand) or base -> flange and base -> camera (eye-to-hand).
pub fn capture_transforms(
    ns: u64,
    flange: &Isometry3<f64>,
    camera_to_base: &Isometry3<f64>,
    eye_in_hand: bool,
) -> FrameTransforms {
    let camera = if eye_in_hand {
        frame_transform(ns, FLANGE, CAMERA, &(flange.inverse() * camera_to_base))
    } else {
        frame_transform(ns, BASE, CAMERA, camera_to_base)
    };
    FrameTransforms {
        transforms: vec![frame_transform(ns, BASE, FLANGE, flange), camera],
    }
}

/// base -> the target's frame, at its estimate.
pub fn target_transform(ns: u64, a: &AttemptRecord) -> FrameTransforms {
    let iso = Isometry3::translation(a.estimate[0], a.estimate[1], a.estimate[2]);
    FrameTransforms {
        transforms: vec![frame_transform(ns, BASE, &target_id(a.index), &iso)],
    }
}
