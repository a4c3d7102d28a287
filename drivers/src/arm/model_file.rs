//! The arm model file: an arm's geometry, limits, tool, workspace and home pose in TOML, in the units
//! of a datasheet (millimetres, degrees), checked field by field.
//!
//! ```toml
//! name = "compact-700mm"
//! home_deg = [0.0, 0.0, 0.0, 0.0, 30.0, 0.0]
//!
//! [opw]                 # OPW parameters, as ROS-Industrial's opw_kinematics lists them
//! a1_mm = 0.0
//! a2_mm = -42.0
//! b_mm = 0.0
//! c1_mm = 399.1
//! c2_mm = 350.0
//! c3_mm = 351.0
//! c4_mm = 82.0
//! offsets_deg = [0.0, 0.0, -90.0, 0.0, 0.0, 0.0]
//! sign_corrections = [1, 1, 1, 1, 1, 1]
//!
//! [[joints]]            # six of them, J1 first
//! min_deg = -170.0
//! max_deg = 170.0
//! max_velocity_deg_s = 288.0
//! max_acceleration_deg_s2 = 600.0
//!
//! [tool]                # flange -> TCP; R = Rz(yaw) Ry(pitch) Rx(roll)
//! xyz_mm = [0.0, 0.0, 120.0]
//! rpy_deg = [0.0, 0.0, 0.0]
//!
//! [workspace]           # the box the TCP may move in, base frame, and the keep-out radius about J1
//! min_mm = [-300.0, -700.0, 50.0]
//! max_mm = [900.0, 700.0, 1100.0]
//! min_radius_mm = 100.0
//! ```
//!
//! Every field is required and no other is allowed. Every refusal is one line naming the file, the
//! field and the value: a limit pair out of order, a speed that is not positive, a home pose outside
//! the limits or the workspace, an upper arm or forearm (c2, c3) that is not positive, a joint offset
//! outside +-360 degrees (which `rs-opw-kinematics` would panic on), a workspace box inside out.
//! The writer ([`ArmModel::to_toml`]) writes every number as the shortest decimal that reads back as
//! the same metres or radians (to the bit where a decimal does, [`shortest_decimal`]), so that a
//! written file reads `170.0`, not `169.99999999999997`, and a model survives a write and a read.

use super::model::{ArmModel, DriveScale, Joints, OpwGeometry, Workspace};
use crate::pose::{PoseMmDeg, RAD_TO_DEG, mm_to_m, shortest_decimal};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::Path;

/// An arm model file is about a kilobyte; anything much larger is not one, and is not read whole.
const MAX_FILE_BYTES: u64 = 1024 * 1024;

/// The comment the writer puts at the top of a file.
const HEADER: &str = "# Arm model (drivers::arm::model_file): lengths in millimetres, angles in degrees, \
                      speeds per second.\n# The tool is flange -> TCP with R = Rz(yaw) Ry(pitch) Rx(roll).\n\n";

/// Why an arm model file cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ModelFileError {
    #[error("{file}: cannot read: {reason}")]
    Read {
        file: String,
        reason: std::io::Error,
    },
    #[error("{file}: cannot write: {reason}")]
    Write {
        file: String,
        reason: std::io::Error,
    },
    /// Not TOML, a field missing or unknown, or of the wrong type.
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

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmFile {
    name: String,
    home_deg: [f64; 6],
    opw: OpwFile,
    joints: [JointFile; 6],
    tool: PoseMmDeg,
    workspace: WorkspaceFile,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct OpwFile {
    a1_mm: f64,
    a2_mm: f64,
    b_mm: f64,
    c1_mm: f64,
    c2_mm: f64,
    c3_mm: f64,
    c4_mm: f64,
    offsets_deg: [f64; 6],
    sign_corrections: [i8; 6],
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JointFile {
    min_deg: f64,
    max_deg: f64,
    max_velocity_deg_s: f64,
    max_acceleration_deg_s2: f64,
    /// The joint's servo drive: position counts per radian at the joint (gear ratio included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    counts_per_rad: Option<f64>,
    /// The drive's count at the joint's zero.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    offset_counts: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorkspaceFile {
    min_mm: [f64; 3],
    max_mm: [f64; 3],
    min_radius_mm: f64,
}

/// Builds the refusals of one file.
struct Check<'a> {
    file: &'a str,
}

impl Check<'_> {
    fn invalid(&self, field: &str, value: impl std::fmt::Debug, why: &str) -> ModelFileError {
        ModelFileError::Invalid {
            file: self.file.to_string(),
            field: field.to_string(),
            value: format!("{value:?}"),
            why: why.to_string(),
        }
    }

    fn finite(&self, field: &str, v: f64) -> Result<f64, ModelFileError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.invalid(field, v, "must be a finite number"))
        }
    }

    fn positive(&self, field: &str, v: f64, what: &str) -> Result<f64, ModelFileError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(field, v, &format!("{what} must be a positive number")))
        }
    }
}

impl ArmFile {
    /// The model of a file, every field checked.
    fn model(&self, file: &str) -> Result<ArmModel, ModelFileError> {
        let c = Check { file };
        if self.name.trim().is_empty() {
            return Err(c.invalid("name", &self.name, "must not be empty"));
        }
        let o = &self.opw;
        for (field, v) in [
            ("opw.a1_mm", o.a1_mm),
            ("opw.a2_mm", o.a2_mm),
            ("opw.b_mm", o.b_mm),
            ("opw.c1_mm", o.c1_mm),
            ("opw.c4_mm", o.c4_mm),
        ] {
            c.finite(field, v)?;
        }
        c.positive("opw.c2_mm", o.c2_mm, "the upper arm length")?;
        c.positive("opw.c3_mm", o.c3_mm, "the forearm length")?;
        for (i, v) in o.offsets_deg.iter().enumerate() {
            if !(v.is_finite() && (-360.0..=360.0).contains(v)) {
                return Err(c.invalid(
                    &format!("opw.offsets_deg[{i}]"),
                    v,
                    "must be within -360 to 360",
                ));
            }
        }
        for (i, s) in o.sign_corrections.iter().enumerate() {
            if s.abs() != 1 {
                return Err(c.invalid(&format!("opw.sign_corrections[{i}]"), s, "must be 1 or -1"));
            }
        }
        let mut joint_limits = [(0.0, 0.0); 6];
        let mut max_joint_velocity = [0.0; 6];
        let mut max_joint_acceleration = [0.0; 6];
        for (i, j) in self.joints.iter().enumerate() {
            let at = |name: &str| format!("joints[{i}].{name}");
            let lo = c.finite(&at("min_deg"), j.min_deg)?;
            let hi = c.finite(&at("max_deg"), j.max_deg)?;
            if lo >= hi {
                return Err(c.invalid(
                    &at("min_deg"),
                    lo,
                    &format!("must be below max_deg ({hi:?})"),
                ));
            }
            joint_limits[i] = (lo.to_radians(), hi.to_radians());
            max_joint_velocity[i] = c
                .positive(&at("max_velocity_deg_s"), j.max_velocity_deg_s, "a speed")?
                .to_radians();
            max_joint_acceleration[i] = c
                .positive(
                    &at("max_acceleration_deg_s2"),
                    j.max_acceleration_deg_s2,
                    "an acceleration",
                )?
                .to_radians();
        }
        let drive_scales = self.drive_scales(&c)?;
        for (k, v) in self.tool.xyz_mm.iter().enumerate() {
            c.finite(&format!("tool.xyz_mm[{k}]"), *v)?;
        }
        for (k, v) in self.tool.rpy_deg.iter().enumerate() {
            c.finite(&format!("tool.rpy_deg[{k}]"), *v)?;
        }
        let w = &self.workspace;
        for k in 0..3 {
            let lo = c.finite(&format!("workspace.min_mm[{k}]"), w.min_mm[k])?;
            let hi = c.finite(&format!("workspace.max_mm[{k}]"), w.max_mm[k])?;
            if lo >= hi {
                return Err(c.invalid(
                    &format!("workspace.min_mm[{k}]"),
                    lo,
                    &format!("must be below workspace.max_mm[{k}] ({hi:?})"),
                ));
            }
        }
        if !(w.min_radius_mm.is_finite() && w.min_radius_mm >= 0.0) {
            return Err(c.invalid(
                "workspace.min_radius_mm",
                w.min_radius_mm,
                "must be zero or a positive number",
            ));
        }
        let mut home: Joints = [0.0; 6];
        for (i, v) in self.home_deg.iter().enumerate() {
            let field = format!("home_deg[{i}]");
            let deg = c.finite(&field, *v)?;
            let (lo, hi) = (self.joints[i].min_deg, self.joints[i].max_deg);
            if !(lo..=hi).contains(&deg) {
                return Err(c.invalid(
                    &field,
                    deg,
                    &format!("outside the limits of joints[{i}], {lo:?} to {hi:?}"),
                ));
            }
            home[i] = deg.to_radians();
        }
        let geometry = OpwGeometry {
            a1: mm_to_m(o.a1_mm),
            a2: mm_to_m(o.a2_mm),
            b: mm_to_m(o.b_mm),
            c1: mm_to_m(o.c1_mm),
            c2: mm_to_m(o.c2_mm),
            c3: mm_to_m(o.c3_mm),
            c4: mm_to_m(o.c4_mm),
            offsets: o.offsets_deg.map(f64::to_radians),
            sign_corrections: o.sign_corrections,
        };
        let model = ArmModel {
            name: self.name.clone(),
            kinematics: geometry.solver(),
            geometry,
            joint_limits,
            max_joint_velocity,
            max_joint_acceleration,
            tool: self.tool.isometry(),
            workspace: Workspace {
                min: Vector3::from(w.min_mm.map(mm_to_m)),
                max: Vector3::from(w.max_mm.map(mm_to_m)),
                min_radius: mm_to_m(w.min_radius_mm),
            },
            home,
            drive_scales,
        };
        // Homing ends here, so the controller must be able to accept it as a joint target.
        let tcp = model.forward(&model.home).translation.vector;
        if !model.workspace.contains(&Point3::from(tcp)) {
            return Err(c.invalid(
                "home_deg",
                self.home_deg,
                &format!(
                    "the TCP there, ({:.1}, {:.1}, {:.1}) mm, is outside the workspace",
                    tcp.x * 1e3,
                    tcp.y * 1e3,
                    tcp.z * 1e3
                ),
            ));
        }
        Ok(model)
    }

    /// The drives' scales: on every joint or on none; each angle within the joint's limits must
    /// be a position an INTEGER32 (CiA 402's 0x607A, 0x6064) holds.
    fn drive_scales(&self, c: &Check) -> Result<Option<[DriveScale; 6]>, ModelFileError> {
        let given = self
            .joints
            .iter()
            .filter(|j| j.counts_per_rad.is_some() || j.offset_counts.is_some())
            .count();
        if given == 0 {
            return Ok(None);
        }
        let mut scales = [DriveScale {
            counts_per_rad: 1.0,
            offset_counts: 0.0,
        }; 6];
        for (i, j) in self.joints.iter().enumerate() {
            let at = |name: &str| format!("joints[{i}].{name}");
            let (Some(cpr), Some(offset)) = (j.counts_per_rad, j.offset_counts) else {
                let missing = if j.counts_per_rad.is_none() {
                    "counts_per_rad"
                } else {
                    "offset_counts"
                };
                return Err(c.invalid(
                    &at(missing),
                    "missing",
                    "drive scales are given on every joint or on none",
                ));
            };
            let cpr = c.positive(&at("counts_per_rad"), cpr, "counts per radian")?;
            let offset = c.finite(&at("offset_counts"), offset)?;
            let reach = j.min_deg.abs().max(j.max_deg.abs()).to_radians() * cpr + offset.abs();
            if reach > f64::from(i32::MAX) {
                return Err(c.invalid(
                    &at("counts_per_rad"),
                    cpr,
                    "the joint's range does not fit a 32-bit drive position",
                ));
            }
            scales[i] = DriveScale {
                counts_per_rad: cpr,
                offset_counts: offset,
            };
        }
        Ok(Some(scales))
    }

    /// The file of a model.
    fn of(m: &ArmModel) -> Self {
        let mm = |v: f64| shortest_decimal(v, 1e3, mm_to_m);
        let deg = |r: f64| shortest_decimal(r, RAD_TO_DEG, f64::to_radians);
        let g = &m.geometry;
        Self {
            name: m.name.clone(),
            home_deg: m.home.map(deg),
            opw: OpwFile {
                a1_mm: mm(g.a1),
                a2_mm: mm(g.a2),
                b_mm: mm(g.b),
                c1_mm: mm(g.c1),
                c2_mm: mm(g.c2),
                c3_mm: mm(g.c3),
                c4_mm: mm(g.c4),
                offsets_deg: g.offsets.map(deg),
                sign_corrections: g.sign_corrections,
            },
            joints: std::array::from_fn(|i| JointFile {
                min_deg: deg(m.joint_limits[i].0),
                max_deg: deg(m.joint_limits[i].1),
                max_velocity_deg_s: deg(m.max_joint_velocity[i]),
                max_acceleration_deg_s2: deg(m.max_joint_acceleration[i]),
                counts_per_rad: m.drive_scales.map(|s| s[i].counts_per_rad),
                offset_counts: m.drive_scales.map(|s| s[i].offset_counts),
            }),
            tool: PoseMmDeg::from_isometry(&m.tool),
            workspace: WorkspaceFile {
                min_mm: m.workspace.min.map(mm).into(),
                max_mm: m.workspace.max.map(mm).into(),
                min_radius_mm: mm(m.workspace.min_radius),
            },
        }
    }
}

/// A TOML error as one line: where, what, and in which field.
fn parse_error(text: &str, file: &str, mut e: toml::de::Error) -> ModelFileError {
    let at = e.span().map_or(String::new(), |span| {
        let before = &text[..span.start.min(text.len())];
        let line = before.matches('\n').count() + 1;
        let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
        format!("line {line}, column {column}: ")
    });
    // Without its input the error shows its message and the keys it was under (`in `joints``)
    // instead of a drawing of the line.
    e.set_input(None);
    let what = e
        .to_string()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    ModelFileError::Parse {
        file: file.to_string(),
        message: format!("{at}{what}"),
    }
}

impl ArmModel {
    /// Reads an arm model file.
    pub fn load(path: &Path) -> Result<ArmModel, ModelFileError> {
        let file = path.display().to_string();
        let read_error = |reason| ModelFileError::Read {
            file: file.clone(),
            reason,
        };
        let mut text = String::new();
        std::fs::File::open(path)
            .map_err(read_error)?
            .take(MAX_FILE_BYTES + 1)
            .read_to_string(&mut text)
            .map_err(read_error)?;
        if text.len() as u64 > MAX_FILE_BYTES {
            return Err(ModelFileError::Parse {
                file,
                message: format!(
                    "larger than {MAX_FILE_BYTES} bytes (an arm model file is about a kilobyte)"
                ),
            });
        }
        Self::parse(&text, &file)
    }

    /// Reads the text of an arm model file called `file` (for messages).
    pub fn parse(text: &str, file: &str) -> Result<ArmModel, ModelFileError> {
        let raw: ArmFile = toml::from_str(text).map_err(|e| parse_error(text, file, e))?;
        raw.model(file)
    }

    /// The model as an arm model file, checked by reading it back: a model whose fields were set
    /// to values a file may not hold is refused with the field, under the name `<arm model NAME>`.
    pub fn to_toml(&self) -> Result<String, ModelFileError> {
        self.render(&format!("<arm model {:?}>", self.name))
    }

    /// Writes the model to `path` ([`ArmModel::to_toml`]).
    pub fn save(&self, path: &Path) -> Result<(), ModelFileError> {
        let file = path.display().to_string();
        let text = self.render(&file)?;
        std::fs::write(path, text).map_err(|reason| ModelFileError::Write { file, reason })
    }

    fn render(&self, file: &str) -> Result<String, ModelFileError> {
        let body = toml::to_string(&ArmFile::of(self)).map_err(|e| ModelFileError::Parse {
            file: file.to_string(),
            message: format!("cannot write as TOML: {e}"),
        })?;
        let text = format!("{HEADER}{body}");
        Self::parse(&text, file)?;
        Ok(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::model::ARM_700MM_TOML;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    const FILE: &str = "arm.toml";

    fn close(a: f64, b: f64, what: &str) {
        assert!((a - b).abs() <= 1e-12, "{what}: {a} != {b}");
    }

    /// Every field of two models, to 1e-12 (metres, radians).
    fn assert_same(a: &ArmModel, b: &ArmModel) {
        assert_eq!(a.name, b.name);
        let (g, h) = (a.geometry(), b.geometry());
        for (what, x, y) in [
            ("a1", g.a1, h.a1),
            ("a2", g.a2, h.a2),
            ("b", g.b, h.b),
            ("c1", g.c1, h.c1),
            ("c2", g.c2, h.c2),
            ("c3", g.c3, h.c3),
            ("c4", g.c4, h.c4),
        ] {
            close(x, y, what);
        }
        assert_eq!(g.sign_corrections, h.sign_corrections);
        for i in 0..6 {
            close(g.offsets[i], h.offsets[i], &format!("offset {i}"));
            close(
                a.joint_limits[i].0,
                b.joint_limits[i].0,
                &format!("min {i}"),
            );
            close(
                a.joint_limits[i].1,
                b.joint_limits[i].1,
                &format!("max {i}"),
            );
            close(
                a.max_joint_velocity[i],
                b.max_joint_velocity[i],
                &format!("vel {i}"),
            );
            close(
                a.max_joint_acceleration[i],
                b.max_joint_acceleration[i],
                &format!("acc {i}"),
            );
            close(a.home[i], b.home[i], &format!("home {i}"));
        }
        let (ta, tb) = (a.tool.to_homogeneous(), b.tool.to_homogeneous());
        for k in 0..16 {
            close(ta[k], tb[k], &format!("tool matrix entry {k}"));
        }
        for k in 0..3 {
            close(
                a.workspace.min[k],
                b.workspace.min[k],
                &format!("workspace min {k}"),
            );
            close(
                a.workspace.max[k],
                b.workspace.max[k],
                &format!("workspace max {k}"),
            );
        }
        close(a.workspace.min_radius, b.workspace.min_radius, "min radius");
    }

    /// The default arm as it was hard-coded before it had a file: the ABB IRB 1200-7/0.7's
    /// ROS-Industrial OPW parameters, its datasheet limits and speeds, a 120 mm gripper.
    fn documented_700mm() -> ArmModel {
        let deg = std::f64::consts::PI / 180.0;
        let geometry = OpwGeometry {
            a1: 0.000,
            a2: -0.042,
            b: 0.000,
            c1: 0.3991,
            c2: 0.350,
            c3: 0.351,
            c4: 0.082,
            offsets: [0.0, 0.0, -std::f64::consts::PI / 2.0, 0.0, 0.0, 0.0],
            sign_corrections: [1; 6],
        };
        ArmModel {
            name: "compact-700mm".to_string(),
            kinematics: geometry.solver(),
            geometry,
            joint_limits: [
                (-170.0 * deg, 170.0 * deg),
                (-100.0 * deg, 130.0 * deg),
                (-200.0 * deg, 70.0 * deg),
                (-270.0 * deg, 270.0 * deg),
                (-130.0 * deg, 130.0 * deg),
                (-360.0 * deg, 360.0 * deg),
            ],
            max_joint_velocity: [288.0, 240.0, 297.0, 400.0, 405.0, 600.0].map(|v| v * deg),
            max_joint_acceleration: [600.0, 500.0, 600.0, 900.0, 900.0, 1200.0].map(|v| v * deg),
            tool: Isometry3::translation(0.0, 0.0, 0.120),
            workspace: Workspace {
                min: Vector3::new(-0.30, -0.70, 0.05),
                max: Vector3::new(0.90, 0.70, 1.10),
                min_radius: 0.10,
            },
            home: [0.0, 0.0, 0.0, 0.0, 30.0 * deg, 0.0],
            drive_scales: Some(
                [10_000.0, 10_000.0, 10_000.0, 5_000.0, 5_000.0, 5_000.0].map(|cpr| DriveScale {
                    counts_per_rad: cpr,
                    offset_counts: 0.0,
                }),
            ),
        }
    }

    /// The shipped file with `from` replaced by `to` inside its `[[joints]]` block `i`.
    fn in_joint(i: usize, from: &str, to: &str) -> String {
        let mut blocks: Vec<String> = ARM_700MM_TOML
            .split("[[joints]]")
            .map(str::to_string)
            .collect();
        assert!(blocks[i + 1].contains(from), "{from} not in joint {i}");
        blocks[i + 1] = blocks[i + 1].replacen(from, to, 1);
        blocks.join("[[joints]]")
    }

    /// The shipped file with `from` (which it must contain once) replaced by `to`.
    fn with(from: &str, to: &str) -> String {
        assert_eq!(ARM_700MM_TOML.matches(from).count(), 1, "{from}");
        ARM_700MM_TOML.replace(from, to)
    }

    /// The refusal of `text`: one line, naming the file and every needle.
    fn refused(text: &str, needles: &[&str]) {
        let e = ArmModel::parse(text, FILE).unwrap_err().to_string();
        assert!(e.starts_with("arm.toml: ") && !e.contains('\n'), "{e}");
        for n in needles {
            assert!(e.contains(n), "{n:?} not in: {e}");
        }
    }

    #[test]
    fn the_shipped_file_is_the_documented_700mm_arm() {
        let (file, documented) = (ArmModel::default_700mm(), documented_700mm());
        assert_same(&file, &documented);
        // Bit for bit, so that runs of the model as it was hard-coded reproduce exactly.
        assert_eq!(file.geometry(), documented.geometry());
        assert_eq!(file.joint_limits, documented.joint_limits);
        assert_eq!(file.max_joint_velocity, documented.max_joint_velocity);
        assert_eq!(
            file.max_joint_acceleration,
            documented.max_joint_acceleration
        );
        assert_eq!(file.tool, documented.tool);
        assert_eq!(file.workspace, documented.workspace);
        assert_eq!(file.home, documented.home);
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/arm_700mm.toml");
        assert_same(
            &ArmModel::load(Path::new(path)).unwrap(),
            &documented_700mm(),
        );
    }

    #[test]
    fn the_shipped_file_is_what_the_writer_writes() {
        let written = ArmModel::default_700mm().to_toml().unwrap();
        assert!(
            written == ARM_700MM_TOML,
            "drivers/models/arm_700mm.toml is not in the writer's form; the writer gives:\n{written}"
        );
    }

    #[test]
    fn a_model_survives_save_and_load() {
        let mut m = documented_700mm();
        m.name = "left arm, row 3".to_string();
        m.geometry.sign_corrections = [1, -1, 1, -1, 1, 1];
        m.geometry.offsets[5] = 0.25;
        m.geometry.b = -0.0123;
        m.kinematics = m.geometry.solver();
        m.joint_limits[3] = (-1.234, 2.5);
        m.max_joint_velocity[2] = 1.0 / 3.0;
        m.tool = Isometry3::from_parts(
            Translation3::new(0.01, -0.02, 0.15),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.9),
        );
        m.workspace.min_radius = 0.0;
        let dir = std::env::temp_dir().join(format!("drivers-armfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("arm.toml");
        m.save(&path).unwrap();
        let back = ArmModel::load(&path).unwrap();
        assert_same(&back, &m);
        let q = [0.3, -0.4, 0.2, 1.0, 0.7, -2.0];
        assert!(
            (back.forward(&q).translation.vector - m.forward(&q).translation.vector).norm() < 1e-12
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn joint_limits_out_of_order_are_refused() {
        refused(
            &in_joint(2, "min_deg = -200.0", "min_deg = 80.0"),
            &["field `joints[2].min_deg` = 80.0", "below max_deg (70.0)"],
        );
        refused(
            &in_joint(0, "max_deg = 170.0", "max_deg = -170.0"),
            &["field `joints[0].min_deg` = -170.0"],
        );
        refused(
            &in_joint(4, "max_deg = 130.0", "max_deg = inf"),
            &["field `joints[4].max_deg` = inf", "finite"],
        );
    }

    #[test]
    fn speeds_that_are_not_finite_and_positive_are_refused() {
        for (i, v, shown) in [(1, "0.0", "0.0"), (3, "-5.0", "-5.0"), (0, "nan", "NaN")] {
            refused(
                &in_joint(
                    i,
                    "max_velocity_deg_s = ",
                    &format!("max_velocity_deg_s = {v} #"),
                ),
                &[
                    &format!("field `joints[{i}].max_velocity_deg_s` = {shown}"),
                    "positive",
                ],
            );
        }
        refused(
            &in_joint(
                5,
                "max_acceleration_deg_s2 = 1200.0",
                "max_acceleration_deg_s2 = inf",
            ),
            &[
                "field `joints[5].max_acceleration_deg_s2` = inf",
                "positive",
            ],
        );
        refused(
            &in_joint(
                2,
                "max_acceleration_deg_s2 = 600.0",
                "max_acceleration_deg_s2 = 0",
            ),
            &["field `joints[2].max_acceleration_deg_s2` = 0.0"],
        );
    }

    #[test]
    fn a_home_pose_outside_the_limits_or_the_workspace_is_refused() {
        refused(
            &with(
                "home_deg = [0.0, 0.0, 0.0, 0.0, 30.0, 0.0]",
                "home_deg = [0.0, 0.0, 0.0, 0.0, 150.0, 0.0]",
            ),
            &["field `home_deg[4]` = 150.0", "joints[4], -130.0 to 130.0"],
        );
        refused(
            &with(
                "home_deg = [0.0, 0.0, 0.0, 0.0, 30.0, 0.0]",
                "home_deg = [0.0, 0.0, 0.0, 0.0, 30.0, -361.0]",
            ),
            &["field `home_deg[5]` = -361.0"],
        );
        // Within the joint limits, but the TCP there is about 0.8 m up, above this box.
        refused(
            &with(
                "max_mm = [900.0, 700.0, 1100.0]",
                "max_mm = [900.0, 700.0, 500.0]",
            ),
            &[
                "field `home_deg` = [0.0, 0.0, 0.0, 0.0, 30.0, 0.0]",
                "outside the workspace",
            ],
        );
    }

    #[test]
    fn bad_opw_parameters_are_refused() {
        refused(
            &with("c2_mm = 350.0", "c2_mm = 0.0"),
            &["field `opw.c2_mm` = 0.0", "upper arm"],
        );
        refused(
            &with("c3_mm = 351.0", "c3_mm = -351.0"),
            &["field `opw.c3_mm` = -351.0", "forearm"],
        );
        refused(
            &with("c1_mm = 399.1", "c1_mm = nan"),
            &["field `opw.c1_mm` = NaN"],
        );
        // rs-opw-kinematics panics on an offset beyond +-360 degrees: refused before it gets there.
        refused(
            &with(
                "offsets_deg = [0.0, 0.0, -90.0,",
                "offsets_deg = [0.0, 0.0, -450.0,",
            ),
            &["field `opw.offsets_deg[2]` = -450.0"],
        );
        refused(
            &with(
                "sign_corrections = [1, 1, 1, 1,",
                "sign_corrections = [1, 1, 1, 0,",
            ),
            &["field `opw.sign_corrections[3]` = 0", "1 or -1"],
        );
    }

    #[test]
    fn a_bad_workspace_tool_or_name_is_refused() {
        refused(
            &with(
                "min_mm = [-300.0, -700.0, 50.0]",
                "min_mm = [-300.0, 800.0, 50.0]",
            ),
            &[
                "field `workspace.min_mm[1]` = 800.0",
                "workspace.max_mm[1] (700.0)",
            ],
        );
        refused(
            &with("min_radius_mm = 100.0", "min_radius_mm = -1.0"),
            &["field `workspace.min_radius_mm` = -1.0"],
        );
        refused(
            &with("xyz_mm = [0.0, 0.0, 120.0]", "xyz_mm = [0.0, inf, 120.0]"),
            &["field `tool.xyz_mm[1]` = inf"],
        );
        refused(
            &with("rpy_deg = [0.0, 0.0, 0.0]", "rpy_deg = [0.0, 0.0, nan]"),
            &["field `tool.rpy_deg[2]` = NaN"],
        );
        refused(
            &with("name = \"compact-700mm\"", "name = \" \""),
            &["field `name` = \" \""],
        );
    }

    #[test]
    fn unknown_missing_and_mistyped_fields_are_refused_with_their_line() {
        refused(
            &with("[opw]\n", "[opw]\nspeed = 3\n"),
            &["line 8, column 1", "unknown field `speed`"],
        );
        refused(
            &in_joint(1, "max_deg = 130.0\n", ""),
            &["missing field `max_deg`", "in `joints`"],
        );
        refused(
            &in_joint(
                1,
                "max_velocity_deg_s = 240.0",
                "max_velocity_deg_s = \"fast\"",
            ),
            &["line 29", "\"fast\"", "max_velocity_deg_s"],
        );
        let (first_five, _) = ARM_700MM_TOML.rsplit_once("[[joints]]").unwrap();
        let five =
            first_five.to_string() + &ARM_700MM_TOML[ARM_700MM_TOML.find("[tool]").unwrap()..];
        refused(&five, &["length 5", "joints"]);
        refused(&with("[workspace]", "[workspace"), &["line 70"]);
        refused(
            &with("name = \"compact-700mm\"\n", ""),
            &["missing field `name`"],
        );
    }

    #[test]
    fn unreadable_files_and_models_that_a_file_may_not_hold() {
        let e = ArmModel::load(Path::new("/nonexistent/arm.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/nonexistent/arm.toml: cannot read"), "{e}");
        let dir = std::env::temp_dir().join(format!("drivers-armfile-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let big = dir.join("big.toml");
        std::fs::write(&big, "#".repeat(MAX_FILE_BYTES as usize + 1)).unwrap();
        let e = ArmModel::load(&big).unwrap_err().to_string();
        assert!(e.contains("big.toml: larger than 1048576 bytes"), "{e}");
        // A model changed in memory to values no file may hold is not written.
        let mut m = ArmModel::default_700mm();
        m.max_joint_velocity[0] = -1.0;
        let e = m.to_toml().unwrap_err().to_string();
        assert!(
            e.contains("field `joints[0].max_velocity_deg_s` = -57.29"),
            "{e}"
        );
        let out = dir.join("out.toml");
        assert!(m.save(&out).is_err() && !out.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[cfg(test)]
mod drive_scale_tests {
    use super::*;
    use crate::arm::model::ARM_700MM_TOML;

    #[test]
    fn drive_scales_are_on_every_joint_or_none_and_fit_32_bits() {
        let m = ArmModel::parse(ARM_700MM_TOML, "arm.toml").unwrap();
        let s = m.drive_scales.unwrap();
        assert_eq!(s[0].counts(0.5), 5000);
        assert!((s[3].radians(-2500) + 0.5).abs() < 1e-12);
        let blocks: Vec<&str> = ARM_700MM_TOML.split("[[joints]]").collect();
        let mut partial = blocks.clone();
        let j2 = blocks[3].replacen("offset_counts = 0.0\n", "", 1);
        partial[3] = &j2;
        let err = ArmModel::parse(&partial.join("[[joints]]"), "arm.toml").unwrap_err();
        assert_eq!(
            err.to_string(),
            "arm.toml: field `joints[2].offset_counts` = \"missing\": drive scales are given on every joint or on none"
        );
        let mut huge = blocks.clone();
        let j0 = blocks[1].replacen("counts_per_rad = 10000.0", "counts_per_rad = 1e9", 1);
        huge[1] = &j0;
        let err = ArmModel::parse(&huge.join("[[joints]]"), "arm.toml").unwrap_err();
        assert!(
            err.to_string()
                .contains("does not fit a 32-bit drive position"),
            "{err}"
        );
        let none: String = ARM_700MM_TOML
            .lines()
            .filter(|l| !l.starts_with("counts_per_rad") && !l.starts_with("offset_counts"))
            .map(|l| format!("{l}\n"))
            .collect();
        assert!(
            ArmModel::parse(&none, "arm.toml")
                .unwrap()
                .drive_scales
                .is_none()
        );
    }
}
