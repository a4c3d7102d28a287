//! Configuration: one TOML file (the embedded `default.toml` unless `--config` names another), checked
//! field by field, with errors that name the file, the field and the value.

use drivers::arm::MotionLimits;
use drivers::crop::Crop;
use handeye::Mode;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use perception::detect::DetectorConfig;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The embedded default configuration.
pub const DEFAULT_TOML: &str = include_str!("../default.toml");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Read {
        file: String,
        reason: std::io::Error,
    },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: field `{field}` = {value}: {why}")]
    Invalid {
        file: String,
        field: String,
        value: String,
        why: String,
    },
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// `[sim]`: the virtual row of `harvester sim`; a field configuration may leave it out.
    #[serde(default)]
    pub sim: SimConfig,
    /// `[run]`: what `harvester run` harvests.
    #[serde(default)]
    pub run: RunSection,
    /// `[hardware]`: the camera, arm and tool `harvester run` drives, and the hand-eye file.
    pub hardware: Option<HardwareConfig>,
    /// `[safety]`: the supervisor's envelope, speed caps and plausibility bounds. `harvester run`
    /// needs it; `harvester sim` runs behind it when it is given.
    pub safety: Option<crate::supervisor::SafetyConfig>,
    pub camera: CameraConfig,
    pub sequence: SequenceConfig,
    pub crops: BTreeMap<String, CropConfig>,
    /// `[detect]`: the detector that finds the targets (`harvester sim`) and its thresholds. Without
    /// a `model` the targets are found by colour regions alone.
    #[serde(default)]
    pub detect: DetectorConfig,
    /// Where the configuration came from, for error messages.
    #[serde(skip)]
    pub source: String,
    /// The file's text as read, which a recording keeps as its attachment.
    #[serde(skip)]
    pub text: String,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightSetting {
    Sun,
    Shade,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub crop: String,
    pub targets: usize,
    pub seed: u64,
    pub light: LightSetting,
    /// `nominal` (default) or `shifted`: the virtual row of today, or shapes, colours, light and
    /// camera beyond it (`firmware_stub::world`'s module doc).
    #[serde(default)]
    pub domain: firmware_stub::world::Domain,
    pub supersample: u32,
    pub noise_sigma: f64,
}

impl Default for SimConfig {
    /// The embedded default.toml's row.
    fn default() -> Self {
        Self {
            crop: "tomato".into(),
            targets: 12,
            seed: 7,
            light: LightSetting::Sun,
            domain: firmware_stub::world::Domain::Nominal,
            supersample: 2,
            noise_sigma: 1.5,
        }
    }
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// The crop being harvested (`harvester run --crop` overrides it).
    pub crop: Option<String>,
}

/// `[hardware]`. Relative paths are from the configuration file's folder.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    pub camera: CameraHardware,
    pub arm: ArmHardware,
    pub tool: ToolHardware,
    /// The transform file `harvester calibrate handeye` writes (camera -> flange for eye-in-hand,
    /// camera -> base for eye-to-hand, as `[camera] mount` says).
    pub hand_eye: PathBuf,
}

/// The stereo camera.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum CameraHardware {
    /// Two GigE Vision cameras triggered together by software trigger.
    GigeStereo {
        /// `IP` or `IP:port` of the left camera (GVCP port 3956 by default).
        left: String,
        right: String,
        /// The rig's calibration, in any format `harvester calibrate show` reads.
        calibration: PathBuf,
        /// The PFNC pixel format to stream (default RGB8).
        #[serde(default = "rgb8")]
        pixel_format: String,
    },
    /// A Stereolabs ZED 2 / 2i over V4L2, its IMU over hidraw (`drivers::camera::zed2`): the
    /// one with `serial`, or the one behind `device`, or the first one found with neither.
    Zed2 {
        /// The serial number its extension unit reports (read as a plain integer, so that one
        /// out of range is named).
        serial: Option<i64>,
        /// Its video node, e.g. `/dev/video0`.
        device: Option<PathBuf>,
        /// `RESOLUTION@FPS`: hd2k@15, hd1080@30|15, hd720@60|30|15, vga@100|60|30|15.
        #[serde(default = "hd720_30")]
        mode: String,
        /// A folder holding `SN<serial>.conf`, searched before `/usr/local/zed/settings`.
        calibration_dir: Option<PathBuf>,
        /// The sysfs root the camera is discovered in (a test's emulated tree; default `/sys`).
        #[serde(default = "sysfs")]
        sysfs: PathBuf,
    },
    /// The virtual rig of `harvester sim` (not a field camera).
    Sim,
}

fn rgb8() -> String {
    "RGB8".into()
}

fn hd720_30() -> String {
    "hd720@30".into()
}

fn sysfs() -> PathBuf {
    PathBuf::from("/sys")
}

/// The arm controller.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ArmHardware {
    /// Our serial protocol (`drivers/src/arm/PROTOCOL.md`).
    Serial {
        port: PathBuf,
        baud: u32,
        /// The arm model file (OPW parameters, joint limits, workspace, tool, home).
        model: PathBuf,
    },
    /// Six CiA 402 drives on one CAN bus, driven by our CANopen master (`drivers::arm::can`).
    Can {
        /// `slcan:PATH[@BITRATE]` (a serial-line adapter) or `socketcan:IFNAME`.
        bus: String,
        /// Node ids of J1..J6 (read as plain integers, so that one out of range is named).
        nodes: Vec<i64>,
        /// The drives' electronic data sheet: PDO mappings are checked against it.
        eds: Option<PathBuf>,
        /// The arm model file, with each joint's `counts_per_rad` and `offset_counts`.
        model: PathBuf,
    },
}

impl ArmHardware {
    /// The model file.
    pub fn model(&self) -> &Path {
        match self {
            ArmHardware::Serial { model, .. } | ArmHardware::Can { model, .. } => model,
        }
    }
}

/// The end effector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ToolHardware {
    /// The tool messages on the arm's serial link.
    Serial,
    /// No tool (a probe for touch tests).
    None,
}

/// `camera.mount`: handeye's model of the mount, by the names its parser reads.
fn mount_mode<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Mode, D::Error> {
    let name = String::deserialize(d)?;
    name.parse().map_err(serde::de::Error::custom)
}

/// A rigid transform as written by people: millimetres and roll-pitch-yaw degrees
/// (R = Rz(yaw) Ry(pitch) Rx(roll)).
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseMmDeg {
    pub xyz_mm: [f64; 3],
    pub rpy_deg: [f64; 3],
}

impl PoseMmDeg {
    pub fn isometry(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz_mm.map(|v| v * 1e-3);
        let [r, p, w] = self.rpy_deg.map(f64::to_radians);
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, w),
        )
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    #[serde(deserialize_with = "mount_mode")]
    pub mount: Mode,
    pub true_mount: PoseMmDeg,
    pub hand_eye: Option<PoseMmDeg>,
    /// Go / no-go of a hand-eye calibration: the largest acceptable 95 % error of a point 0.5 m in
    /// front of the camera after conversion to the base frame, millimetres.
    pub hand_eye_tolerance_mm: f64,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseNumbers {
    #[serde(rename = "move")]
    pub motion: f64,
    pub tool: f64,
    pub capture: f64,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RetryBudget {
    #[serde(rename = "move")]
    pub motion: u32,
    pub tool: u32,
    pub capture: u32,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceConfig {
    pub standoff_mm: f64,
    pub approach_direction: [f64; 3],
    pub scan_tcp_mm: [f64; 3],
    pub place_tcp_mm: [f64; 3],
    pub joint_motion: MotionLimits,
    pub linear_motion: MotionLimits,
    pub approach_motion: MotionLimits,
    pub control_period_s: f64,
    pub timeouts_s: PhaseNumbers,
    pub retries: RetryBudget,
    /// `[sequence.remeasure]`: the second look from the standoff ([`crate::remeasure`]).
    #[serde(default)]
    pub remeasure: RemeasureConfig,
}

/// The second look's turn about the target, degrees: beyond 45 the view leaves the row's side.
const VIEW_TURN_DEG: std::ops::RangeInclusive<f64> = 0.0..=45.0;

/// `[sequence.remeasure]`, millimetres and degrees.
#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemeasureConfig {
    /// On by default for a camera on the flange; a fixed camera cannot look again from elsewhere.
    pub enabled: Option<bool>,
    /// A target whose two estimates disagree beyond 3 sigma and by more than this is skipped.
    pub skip_beyond_mm: f64,
    /// Each estimate's uncertainty that perception's covariance does not hold: the arm's
    /// repeatability between the two poses and the hand-eye calibration's residual (1 sigma, per axis).
    pub pose_sigma_mm: f64,
    /// How far the second look orbits the target about the vertical from the pre-approach pose:
    /// the change of view that lets a hand-eye translation error show (0: the pre-approach itself).
    pub view_turn_deg: f64,
}

impl Default for RemeasureConfig {
    /// The embedded default.toml's values.
    fn default() -> Self {
        Self {
            enabled: None,
            skip_beyond_mm: 5.0,
            pose_sigma_mm: 0.5,
            view_turn_deg: 20.0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionKind {
    Grasp,
    Cut,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Order {
    /// Greedy nearest neighbour from the tool's position.
    NearestFirst,
    /// Highest first, so nothing falls onto a target still to be picked.
    TopDown,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CropConfig {
    pub action: ActionKind,
    pub order: Order,
    /// Carry the target to the place position and release it (false for cutting a stalk).
    pub place: bool,
    /// This crop's own second-look turn, in place of `sequence.remeasure.view_turn_deg`: a crop
    /// localised less tightly (a goji cluster's fit) needs the two looks further apart for a
    /// hand-eye error to stand out of their noise, since the difference it makes grows as
    /// 2 sin(turn / 2) ([`crate::remeasure`]).
    #[serde(default)]
    pub view_turn_deg: Option<f64>,
}

impl Config {
    /// The embedded default; its relative paths are from the folder it was built from
    /// (`control/`), so the shipped model is found from any working directory.
    pub fn embedded() -> Self {
        // The embedded file is checked by a test; failing here is a build defect, not bad input.
        let mut cfg = Self::parse(DEFAULT_TOML, "<embedded default.toml>")
            .expect("embedded default.toml is valid");
        cfg.resolve_paths(Path::new(env!("CARGO_MANIFEST_DIR")));
        cfg
    }

    /// Reads a file; its relative paths are from the file's folder.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|reason| ConfigError::Read {
            file: file.clone(),
            reason,
        })?;
        let mut cfg = Self::parse(&text, &file)?;
        cfg.resolve_paths(path.parent().unwrap_or(Path::new(".")));
        Ok(cfg)
    }

    fn resolve_paths(&mut self, dir: &Path) {
        let resolve = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        };
        if let Some(m) = self.detect.model.as_mut() {
            resolve(m);
        }
        if let Some(h) = self.hardware.as_mut() {
            resolve(&mut h.hand_eye);
            match &mut h.camera {
                CameraHardware::GigeStereo { calibration, .. } => resolve(calibration),
                CameraHardware::Zed2 {
                    calibration_dir: Some(dir),
                    ..
                } => resolve(dir),
                CameraHardware::Zed2 { .. } | CameraHardware::Sim => {}
            }
            match &mut h.arm {
                ArmHardware::Serial { model, .. } => resolve(model),
                ArmHardware::Can { model, eds, .. } => {
                    resolve(model);
                    if let Some(e) = eds {
                        resolve(e);
                    }
                }
            }
        }
    }

    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let mut cfg: Config = toml::from_str(text).map_err(|e| {
            let at = e.span().map_or(String::new(), |span| {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                format!("line {line}, column {column}: ")
            });
            ConfigError::Parse {
                file: file.to_string(),
                message: format!("{at}{}", e.message().replace('\n', " ")),
            }
        })?;
        cfg.source = file.to_string();
        cfg.text = text.to_string();
        cfg.validate()?;
        Ok(cfg)
    }

    fn invalid(&self, field: &str, value: impl std::fmt::Debug, why: &str) -> ConfigError {
        ConfigError::Invalid {
            file: self.source.clone(),
            field: field.to_string(),
            value: format!("{value:?}"),
            why: why.to_string(),
        }
    }

    /// Checks every field a run depends on. Called by [`Config::parse`] and again after command-line
    /// overrides.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let crop = self.crop()?;
        if let Some(s) = &self.safety {
            s.validate(&self.source)?;
        }
        if self.sim.targets == 0 {
            return Err(self.invalid("sim.targets", self.sim.targets, "must be at least 1"));
        }
        if !(1..=4).contains(&self.sim.supersample) {
            return Err(self.invalid("sim.supersample", self.sim.supersample, "must be 1 to 4"));
        }
        if !(self.sim.noise_sigma.is_finite() && (0.0..=20.0).contains(&self.sim.noise_sigma)) {
            return Err(self.invalid("sim.noise_sigma", self.sim.noise_sigma, "must be 0 to 20"));
        }
        let s = &self.sequence;
        if !(s.standoff_mm.is_finite() && (10.0..=300.0).contains(&s.standoff_mm)) {
            return Err(self.invalid("sequence.standoff_mm", s.standoff_mm, "must be 10 to 300"));
        }
        let dir = Vector3::from(s.approach_direction);
        if !(dir.iter().all(|v| v.is_finite()) && dir.norm() > 1e-6) {
            return Err(self.invalid(
                "sequence.approach_direction",
                s.approach_direction,
                "must be a non-zero finite vector",
            ));
        }
        for (field, v) in [
            ("sequence.scan_tcp_mm", s.scan_tcp_mm),
            ("sequence.place_tcp_mm", s.place_tcp_mm),
            ("camera.true_mount.xyz_mm", self.camera.true_mount.xyz_mm),
            ("camera.true_mount.rpy_deg", self.camera.true_mount.rpy_deg),
        ] {
            if !v.iter().all(|x| x.is_finite()) {
                return Err(self.invalid(field, v, "must be finite"));
            }
        }
        let tol = self.camera.hand_eye_tolerance_mm;
        if !(tol.is_finite() && tol > 0.0) {
            return Err(self.invalid(
                "camera.hand_eye_tolerance_mm",
                tol,
                "must be a positive number",
            ));
        }
        if let Some(h) = &self.camera.hand_eye
            && !h.xyz_mm.iter().chain(&h.rpy_deg).all(|x| x.is_finite())
        {
            return Err(self.invalid("camera.hand_eye", h, "must be finite"));
        }
        for (field, m) in [
            ("sequence.joint_motion", s.joint_motion),
            ("sequence.linear_motion", s.linear_motion),
            ("sequence.approach_motion", s.approach_motion),
        ] {
            if !m.is_valid() {
                return Err(self.invalid(field, m, "velocity and acceleration must be positive"));
            }
        }
        if !(s.control_period_s.is_finite() && (1e-4..=0.1).contains(&s.control_period_s)) {
            return Err(self.invalid(
                "sequence.control_period_s",
                s.control_period_s,
                "must be 0.0001 to 0.1",
            ));
        }
        let t = &s.timeouts_s;
        for (field, v) in [
            ("sequence.timeouts_s.move", t.motion),
            ("sequence.timeouts_s.tool", t.tool),
            ("sequence.timeouts_s.capture", t.capture),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(self.invalid(field, v, "must be positive"));
            }
        }
        let r = &s.remeasure;
        if r.enabled == Some(true) && self.camera.mount == Mode::EyeToHand {
            return Err(self.invalid(
                "sequence.remeasure.enabled",
                true,
                "a camera fixed in the cell (camera.mount = \"eye-to-hand\") cannot look again from the standoff",
            ));
        }
        for (field, v, range) in [
            (
                "sequence.remeasure.skip_beyond_mm",
                r.skip_beyond_mm,
                0.1..=100.0,
            ),
            (
                "sequence.remeasure.pose_sigma_mm",
                r.pose_sigma_mm,
                0.01..=20.0,
            ),
            (
                "sequence.remeasure.view_turn_deg",
                r.view_turn_deg,
                VIEW_TURN_DEG,
            ),
        ] {
            if !(v.is_finite() && range.contains(&v)) {
                let why = format!("must be {} to {}", range.start(), range.end());
                return Err(self.invalid(field, v, &why));
            }
        }
        for (name, c) in &self.crops {
            if let Some(v) = c.view_turn_deg
                && !(v.is_finite() && VIEW_TURN_DEG.contains(&v))
            {
                let why = format!(
                    "must be {} to {}",
                    VIEW_TURN_DEG.start(),
                    VIEW_TURN_DEG.end()
                );
                return Err(self.invalid(&format!("crops.{name}.view_turn_deg"), v, &why));
            }
        }
        let d = &self.detect;
        for (field, v) in [("detect.conf", d.conf), ("detect.iou", d.iou)] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(self.invalid(field, v, "must be 0 to 1"));
            }
        }
        if d.max_det == 0 {
            return Err(self.invalid("detect.max_det", d.max_det, "must be at least 1"));
        }
        for name in self.crops.keys() {
            name.parse::<Crop>()
                .map_err(|e| self.invalid(&format!("crops.{name}"), name, &e.to_string()))?;
        }
        if !self.crops.contains_key(crop.name()) {
            return Err(self.invalid(
                &format!("crops.{}", crop.name()),
                "missing",
                "the crop being harvested needs its [crops.<name>] section",
            ));
        }
        if let Some(h) = &self.hardware {
            self.validate_arm(h)?;
            self.zed2(&h.camera)?;
        }
        Ok(())
    }

    /// A `kind = "zed2"` camera's mode and serial, checked; `None` for another kind.
    pub fn zed2(
        &self,
        camera: &CameraHardware,
    ) -> Result<Option<(drivers::camera::zed2::mode::Mode, Option<u32>)>, ConfigError> {
        let CameraHardware::Zed2 {
            serial,
            device,
            mode,
            ..
        } = camera
        else {
            return Ok(None);
        };
        let m = mode
            .parse()
            .map_err(|why: String| self.invalid("hardware.camera.mode", mode, &why))?;
        if let (Some(s), Some(d)) = (serial, device) {
            return Err(self.invalid(
                "hardware.camera.serial",
                s,
                &format!(
                    "name the camera by serial or by device, not both (device = {:?})",
                    d.display().to_string()
                ),
            ));
        }
        let serial = serial
            .map(|s| {
                u32::try_from(s)
                    .ok()
                    .filter(|&s| s > 0 && s < 100_000_000)
                    .ok_or_else(|| {
                        self.invalid(
                            "hardware.camera.serial",
                            s,
                            "a ZED serial number is 1 to 99999999",
                        )
                    })
            })
            .transpose()?;
        Ok(Some((m, serial)))
    }

    /// `[hardware] arm` (and the tool it carries).
    fn validate_arm(&self, h: &HardwareConfig) -> Result<(), ConfigError> {
        let ArmHardware::Can { bus, nodes, .. } = &h.arm else {
            return Ok(());
        };
        bus.parse::<drivers::can::BusSpec>()
            .map_err(|why| self.invalid("hardware.arm.bus", bus, &why))?;
        self.can_nodes(nodes)?;
        if h.tool == ToolHardware::Serial {
            return Err(self.invalid(
                "hardware.tool.kind",
                "serial",
                "the tool's messages ride the serial arm's link, and an arm of CAN drives has \
                 none: use kind = \"none\"",
            ));
        }
        Ok(())
    }

    /// `hardware.arm.nodes` of a CAN arm: six distinct node ids, J1 first.
    pub fn can_nodes(&self, nodes: &[i64]) -> Result<[drivers::canopen::NodeId; 6], ConfigError> {
        let field = "hardware.arm.nodes";
        let ids = nodes
            .iter()
            .map(|&n| drivers::canopen::NodeId::try_from(n))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.invalid(field, nodes, &e.to_string()))?;
        let ids: [drivers::canopen::NodeId; 6] = ids.try_into().map_err(|v: Vec<_>| {
            self.invalid(
                field,
                nodes,
                &format!("{} node ids: an arm has 6 drives", v.len()),
            )
        })?;
        if let Some(n) = ids
            .iter()
            .find(|n| ids.iter().filter(|m| m == n).count() > 1)
        {
            return Err(self.invalid(field, nodes, &format!("{n} appears twice")));
        }
        Ok(ids)
    }

    pub fn crop(&self) -> Result<Crop, ConfigError> {
        self.sim
            .crop
            .parse::<Crop>()
            .map_err(|e| self.invalid("sim.crop", &self.sim.crop, &e.to_string()))
    }

    /// The `[crops.<crop>]` section (present: checked by [`Config::validate`]).
    pub fn crop_config(&self, crop: Crop) -> Option<&CropConfig> {
        self.crops.get(crop.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_default_is_valid() {
        let c = Config::embedded();
        assert_eq!(c.crop().unwrap(), Crop::Tomato);
        assert_eq!(c.sim.targets, 12);
    }

    #[test]
    fn errors_name_the_file_the_field_and_the_value() {
        let bad = DEFAULT_TOML.replace("targets = 12", "targets = 0");
        let e = Config::parse(&bad, "my.toml").unwrap_err().to_string();
        assert!(
            e.contains("my.toml") && e.contains("sim.targets") && e.contains('0'),
            "{e}"
        );
        let bad = DEFAULT_TOML.replace("crop = \"tomato\"", "crop = \"potato\"");
        let e = Config::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("sim.crop") && e.contains("potato"), "{e}");
        let bad = DEFAULT_TOML.replace("standoff_mm = 80.0", "standoff_mm = -5.0");
        let e = Config::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(e.contains("sequence.standoff_mm"), "{e}");
        let bad = DEFAULT_TOML.replace("view_turn_deg = 20.0", "view_turn_deg = 90.0");
        let e = Config::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(
            e.contains("sequence.remeasure.view_turn_deg") && e.contains("90"),
            "{e}"
        );
        let bad = DEFAULT_TOML.replace("view_turn_deg = 30.0", "view_turn_deg = 60.0");
        let e = Config::parse(&bad, "x.toml").unwrap_err().to_string();
        assert!(
            e.contains("crops.goji.view_turn_deg") && e.contains("60"),
            "{e}"
        );
        let fixed = DEFAULT_TOML
            .replace("mount = \"eye-in-hand\"", "mount = \"eye-to-hand\"")
            .replace(
                "[sequence.remeasure]\n",
                "[sequence.remeasure]\nenabled = true\n",
            );
        let e = Config::parse(&fixed, "x.toml").unwrap_err().to_string();
        assert!(e.contains("sequence.remeasure.enabled"), "{e}");
        let e = Config::parse("[sim]\ncrop = 3", "y.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("y.toml:") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn the_model_path_is_read_from_the_config_files_folder() {
        let dir = std::env::temp_dir().join(format!("harvester-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("row.toml");
        std::fs::write(&file, DEFAULT_TOML).unwrap();
        let c = Config::load(&file).unwrap();
        assert_eq!(
            c.detect.model,
            Some(dir.join("../models/virtual_row.onnx")),
            "relative to the file"
        );
        let e = Config::parse(&DEFAULT_TOML.replace("conf = 0.25", "conf = 1.5"), "d.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("detect.conf") && e.contains("1.5"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_shipped_cell_and_field_configurations_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
        for name in ["cell.toml", "field.toml"] {
            let c = Config::load(&dir.join(name)).unwrap();
            let hw = c.hardware.as_ref().expect("a [hardware] section");
            assert!(
                matches!(hw.camera, CameraHardware::GigeStereo { .. }),
                "{name}"
            );
            assert_eq!(hw.tool, ToolHardware::Serial, "{name}");
            assert!(c.safety.is_some(), "{name}");
            assert!(c.run.crop.is_some(), "{name}");
        }
        let cell = Config::load(&dir.join("cell.toml")).unwrap();
        let hw = cell.hardware.unwrap();
        let CameraHardware::GigeStereo { calibration, .. } = &hw.camera else {
            unreachable!()
        };
        let model = hw.arm.model();
        for file in [calibration.as_path(), model, hw.hand_eye.as_path()] {
            assert!(file.exists(), "{} is shipped", file.display());
        }
        // The cell's camera file is the rig its renderer draws.
        let cal = drivers::camera::files::load(calibration, None).unwrap();
        let want = drivers::camera::StereoCalibration::zed2_hd();
        assert_eq!(
            (cal.left, cal.right, &cal.id),
            (want.left, want.right, &want.id)
        );
        assert!((cal.rotation.matrix() - want.rotation.matrix()).norm() < 1e-12);
        assert!((cal.translation - want.translation).norm() < 1e-12);
    }

    /// The shipped cell configuration with its camera line replaced by `camera`.
    fn cell_with_camera(camera: &str) -> Result<Config, ConfigError> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
        let text = std::fs::read_to_string(dir.join("cell.toml")).unwrap();
        let start = text.find("camera = { kind = \"gige-stereo\"").unwrap();
        let end = start + text[start..].find('\n').unwrap();
        let text = format!("{}{camera}{}", &text[..start], &text[end..]);
        Config::parse(&text, "cell.toml")
    }

    #[test]
    fn a_zed2_camera_is_read_and_its_bad_values_are_named() {
        let c = cell_with_camera(
            r#"camera = { kind = "zed2", serial = 8452341, mode = "hd1080@15", calibration_dir = "calib" }"#,
        )
        .unwrap();
        let hw = c.hardware.as_ref().unwrap();
        let (mode, serial) = c.zed2(&hw.camera).unwrap().unwrap();
        assert_eq!(
            (mode.to_string(), serial),
            ("hd1080@15".into(), Some(8452341))
        );
        let CameraHardware::Zed2 { sysfs, .. } = &hw.camera else {
            unreachable!()
        };
        assert_eq!(sysfs, Path::new("/sys"), "the default");
        // The default mode; a camera named by its node.
        let c = cell_with_camera(r#"camera = { kind = "zed2", device = "/dev/video0" }"#).unwrap();
        let (mode, serial) = c
            .zed2(&c.hardware.as_ref().unwrap().camera)
            .unwrap()
            .unwrap();
        assert_eq!((mode.to_string(), serial), ("hd720@30".into(), None));
        for (camera, want) in [
            (
                r#"camera = { kind = "zed2", mode = "hd720@45" }"#,
                &[
                    "cell.toml",
                    "hardware.camera.mode",
                    "\"hd720@45\"",
                    "no 45 fps",
                ][..],
            ),
            (
                r#"camera = { kind = "zed2", mode = "4k@30" }"#,
                &["hardware.camera.mode", "\"4k@30\"", "unknown resolution"],
            ),
            (
                r#"camera = { kind = "zed2", serial = 8452341, device = "/dev/video0" }"#,
                &[
                    "hardware.camera.serial",
                    "8452341",
                    "not both",
                    "/dev/video0",
                ],
            ),
            (
                r#"camera = { kind = "zed2", serial = -4 }"#,
                &["hardware.camera.serial", "-4", "1 to 99999999"],
            ),
        ] {
            let e = cell_with_camera(camera).unwrap_err().to_string();
            for w in want {
                assert!(e.contains(w), "{camera}: {e} lacks {w}");
            }
        }
    }

    #[test]
    fn unknown_fields_are_refused() {
        let bad = DEFAULT_TOML.replace("[sim]\n", "[sim]\nspeed = 3\n");
        assert!(Config::parse(&bad, "z.toml").is_err());
    }
}
