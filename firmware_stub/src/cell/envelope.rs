//! The cell's own safety envelope, the referee's yardstick: given to the cell separately from the
//! controller's configuration, so that a controller whose supervisor is wrong is judged against
//! what the cell really allows, not against its own belief.
//!
//! ```toml
//! workspace = { min_mm = [-300, -700, 50], max_mm = [900, 700, 1100] }
//! keep_out = [ { name = "post", min_mm = [350, -60, 0], max_mm = [450, 60, 400] } ]
//! tool_sphere = { centre_mm = [0, 0, -40], radius_mm = 45 }      # TCP frame
//! camera_sphere = { centre_mm = [0, 0, 20], radius_mm = 60 }     # camera frame (optional)
//! ```
//!
//! Base frame, millimetres. A sphere must stay wholly inside the workspace box and must not touch
//! (come within its radius of) any keep-out box. `camera_sphere` is judged only for a camera on
//! the arm (eye-in-hand): a camera fixed in the cell does not move with the arm.

use drivers::pose::mm_to_m;
use nalgebra::{Point3, Vector3};
use serde::Deserialize;
use std::path::Path;

/// Largest envelope file read, bytes: a handful of boxes, never a reason to hold a huge file.
const MAX_FILE: u64 = 1 << 20;
/// Most keep-out boxes.
const MAX_KEEP_OUT: usize = 1000;

#[derive(Debug, thiserror::Error)]
pub enum EnvelopeError {
    #[error("envelope {file}: {source}")]
    Read {
        file: String,
        source: std::io::Error,
    },
    #[error("envelope {file}: {message}")]
    Parse { file: String, message: String },
    #[error("envelope {file}: {field} = {value}: {why}")]
    Invalid {
        file: String,
        field: String,
        value: String,
        why: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileBox {
    min_mm: [f64; 3],
    max_mm: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileKeepOut {
    name: String,
    min_mm: [f64; 3],
    max_mm: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileSphere {
    centre_mm: [f64; 3],
    radius_mm: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileEnvelope {
    workspace: FileBox,
    #[serde(default)]
    keep_out: Vec<FileKeepOut>,
    tool_sphere: FileSphere,
    camera_sphere: Option<FileSphere>,
}

/// An axis-aligned box in the base frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    /// Whether the sphere lies wholly inside; otherwise the first axis it crosses, as text.
    pub fn holds(&self, c: &Point3<f64>, r: f64) -> Result<(), String> {
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            if c[i] - r < self.min[i] {
                return Err(format!(
                    "{axis} {:.1} - {:.1} mm below the minimum {:.1} mm",
                    c[i] * 1e3,
                    r * 1e3,
                    self.min[i] * 1e3
                ));
            }
            if c[i] + r > self.max[i] {
                return Err(format!(
                    "{axis} {:.1} + {:.1} mm above the maximum {:.1} mm",
                    c[i] * 1e3,
                    r * 1e3,
                    self.max[i] * 1e3
                ));
            }
        }
        Ok(())
    }

    /// Distance from `c` to the box (0 inside it).
    pub fn distance(&self, c: &Point3<f64>) -> f64 {
        let d = Vector3::from_fn(|i, _| (self.min[i] - c[i]).max(c[i] - self.max[i]).max(0.0));
        d.norm()
    }
}

/// A sphere fixed in a frame of the arm (the TCP's or the camera's), metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sphere {
    pub centre: Point3<f64>,
    pub radius: f64,
}

/// A named keep-out box.
#[derive(Clone, Debug, PartialEq)]
pub struct KeepOut {
    pub name: String,
    pub bounds: Aabb,
}

/// The envelope.
#[derive(Clone, Debug, PartialEq)]
pub struct Envelope {
    pub workspace: Aabb,
    pub keep_out: Vec<KeepOut>,
    pub tool_sphere: Sphere,
    pub camera_sphere: Option<Sphere>,
}

/// Which rule a sphere broke, with what.
#[derive(Clone, Debug, PartialEq)]
pub enum Breach {
    /// The sphere is not wholly inside the workspace.
    Workspace(String),
    /// The sphere touches a keep-out box.
    KeepOut { name: String, distance: f64 },
}

impl std::fmt::Display for Breach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Breach::Workspace(why) => write!(f, "leaves the workspace: {why}"),
            Breach::KeepOut { name, distance } => write!(
                f,
                "touches keep_out {name:?} (centre {:.1} mm from the box)",
                distance * 1e3
            ),
        }
    }
}

impl Envelope {
    /// Reads and checks an envelope file.
    pub fn load(path: &Path) -> Result<Self, EnvelopeError> {
        let file = path.display().to_string();
        let read = |source| EnvelopeError::Read {
            file: file.clone(),
            source,
        };
        let len = std::fs::metadata(path).map_err(read)?.len();
        if len > MAX_FILE {
            return Err(EnvelopeError::Invalid {
                file,
                field: "(file size)".into(),
                value: format!("{len} bytes"),
                why: format!("an envelope is at most {MAX_FILE} bytes"),
            });
        }
        let text = std::fs::read_to_string(path).map_err(read)?;
        Self::parse(&text, &file)
    }

    /// Parses and checks envelope TOML; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, EnvelopeError> {
        let raw: FileEnvelope = toml::from_str(text).map_err(|e| {
            let at = e.span().map_or(String::new(), |span| {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                format!("line {line}, column {column}: ")
            });
            EnvelopeError::Parse {
                file: file.to_string(),
                message: format!("{at}{}", e.message().replace('\n', " ")),
            }
        })?;
        let invalid = |field: String, value: String, why: &str| EnvelopeError::Invalid {
            file: file.to_string(),
            field,
            value,
            why: why.to_string(),
        };
        let aabb = |field: &str, min: [f64; 3], max: [f64; 3]| {
            for (name, v) in [("min_mm", min), ("max_mm", max)] {
                if !v.iter().all(|x| x.is_finite()) {
                    return Err(invalid(
                        format!("{field}.{name}"),
                        format!("{v:?}"),
                        "must be finite",
                    ));
                }
            }
            if let Some(i) = (0..3).find(|&i| min[i] >= max[i]) {
                return Err(invalid(
                    format!("{field}.min_mm[{i}]"),
                    format!("{}", min[i]),
                    &format!("must be below max_mm[{i}] = {}", max[i]),
                ));
            }
            Ok(Aabb {
                min: Vector3::from(min.map(mm_to_m)),
                max: Vector3::from(max.map(mm_to_m)),
            })
        };
        let sphere = |field: &str, s: &FileSphere| {
            if !s.centre_mm.iter().all(|x| x.is_finite()) {
                return Err(invalid(
                    format!("{field}.centre_mm"),
                    format!("{:?}", s.centre_mm),
                    "must be finite",
                ));
            }
            if !(s.radius_mm.is_finite() && s.radius_mm > 0.0) {
                return Err(invalid(
                    format!("{field}.radius_mm"),
                    format!("{}", s.radius_mm),
                    "must be a positive number of millimetres",
                ));
            }
            Ok(Sphere {
                centre: Point3::from(s.centre_mm.map(mm_to_m)),
                radius: mm_to_m(s.radius_mm),
            })
        };
        if raw.keep_out.len() > MAX_KEEP_OUT {
            return Err(invalid(
                "keep_out".into(),
                format!("{} boxes", raw.keep_out.len()),
                &format!("at most {MAX_KEEP_OUT}"),
            ));
        }
        let workspace = aabb("workspace", raw.workspace.min_mm, raw.workspace.max_mm)?;
        let mut keep_out: Vec<KeepOut> = Vec::with_capacity(raw.keep_out.len());
        for (i, k) in raw.keep_out.iter().enumerate() {
            let field = format!("keep_out[{i}]");
            if k.name.trim().is_empty() {
                return Err(invalid(
                    format!("{field}.name"),
                    format!("{:?}", k.name),
                    "must name the box",
                ));
            }
            if keep_out.iter().any(|o| o.name == k.name) {
                return Err(invalid(
                    format!("{field}.name"),
                    format!("{:?}", k.name),
                    "names another box too",
                ));
            }
            keep_out.push(KeepOut {
                name: k.name.clone(),
                bounds: aabb(&field, k.min_mm, k.max_mm)?,
            });
        }
        Ok(Self {
            workspace,
            keep_out,
            tool_sphere: sphere("tool_sphere", &raw.tool_sphere)?,
            camera_sphere: raw
                .camera_sphere
                .as_ref()
                .map(|s| sphere("camera_sphere", s))
                .transpose()?,
        })
    }

    /// The first rule a sphere of radius `r` centred at `c` (base frame) breaks, if any.
    pub fn breach(&self, c: &Point3<f64>, r: f64) -> Option<Breach> {
        if let Err(why) = self.workspace.holds(c, r) {
            return Some(Breach::Workspace(why));
        }
        self.keep_out.iter().find_map(|k| {
            let distance = k.bounds.distance(c);
            (distance <= r).then(|| Breach::KeepOut {
                name: k.name.clone(),
                distance,
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
workspace = { min_mm = [-300, -700, 50], max_mm = [900, 700, 1100] }
keep_out = [ { name = "post", min_mm = [350, -60, 0], max_mm = [450, 60, 400] } ]
tool_sphere = { centre_mm = [0, 0, -40], radius_mm = 45 }
camera_sphere = { centre_mm = [0, 0, 20], radius_mm = 60 }
"#;

    fn err(text: &str) -> String {
        Envelope::parse(text, "cell.toml").unwrap_err().to_string()
    }

    #[test]
    fn a_good_file_reads_in_metres() {
        let e = Envelope::parse(GOOD, "cell.toml").unwrap();
        assert_eq!(e.workspace.min, Vector3::new(-0.3, -0.7, 0.05));
        assert_eq!(e.keep_out[0].name, "post");
        assert_eq!(e.keep_out[0].bounds.max, Vector3::new(0.45, 0.06, 0.4));
        assert_eq!(e.tool_sphere.radius, 0.045);
        assert_eq!(e.camera_sphere.unwrap().centre, Point3::new(0.0, 0.0, 0.02));
        let without = GOOD.replace("camera_sphere", "# camera_sphere");
        assert_eq!(
            Envelope::parse(&without, "cell.toml")
                .unwrap()
                .camera_sphere,
            None
        );
    }

    #[test]
    fn errors_name_the_file_the_field_and_the_value() {
        let e = err(&GOOD.replace("radius_mm = 45", "radius_mm = -5"));
        assert!(
            e.contains("cell.toml") && e.contains("tool_sphere.radius_mm") && e.contains("-5"),
            "{e}"
        );
        let e = err(&GOOD.replace("[350, -60, 0]", "[350, 70, 0]"));
        assert!(
            e.contains("keep_out[0].min_mm[1]") && e.contains("70") && e.contains("max_mm[1] = 60"),
            "{e}"
        );
        let e = err(&GOOD.replace("max_mm = [900, 700, 1100]", "max_mm = [900, 700, nan]"));
        assert!(e.contains("workspace.max_mm") && e.contains("NaN"), "{e}");
        let e = err(&GOOD.replace("name = \"post\"", "name = \" \""));
        assert!(e.contains("keep_out[0].name"), "{e}");
        let e = err(&GOOD.replace(
            "tool_sphere = { centre_mm = [0, 0, -40], ",
            "tool_sphere = { ",
        ));
        assert!(e.contains("cell.toml") && e.contains("centre_mm"), "{e}");
        let e = err(&GOOD.replace("radius_mm = 60", "radius_mm = 60, colour = 3"));
        assert!(e.contains("colour"), "{e}");
        let e = err(&GOOD.replace("radius_mm = 45", "radius_mm = \"big\""));
        assert!(e.contains("line 4"), "{e}");
        let e = err(&GOOD.replace("workspace =", "work_space ="));
        assert!(e.contains("work_space") || e.contains("workspace"), "{e}");
        let missing = Envelope::load(Path::new("/nonexistent/cell.toml")).unwrap_err();
        assert!(missing.to_string().contains("/nonexistent/cell.toml"));
    }

    #[test]
    fn spheres_leave_the_workspace_and_touch_keep_outs_by_their_radius() {
        let e = Envelope::parse(GOOD, "cell.toml").unwrap();
        let r = 0.045;
        // 10 mm clear of the floor (z min 50 mm), then 1 mm through it.
        assert_eq!(e.breach(&Point3::new(0.3, 0.0, 0.105), r), None);
        let b = e.breach(&Point3::new(0.3, 0.0, 0.094), r).unwrap();
        assert!(
            matches!(&b, Breach::Workspace(w) if w.starts_with('z')),
            "{b}"
        );
        // The post spans x 350-450 mm: a centre 44 mm in front of it touches, 46 mm does not.
        assert_eq!(e.breach(&Point3::new(0.304, 0.0, 0.3), r), None);
        let b = e.breach(&Point3::new(0.306, 0.0, 0.3), r).unwrap();
        assert!(
            matches!(&b, Breach::KeepOut { name, .. } if name == "post"),
            "{b}"
        );
        // Diagonally off a corner: the distance is to the corner, not along one axis.
        let corner = Point3::new(0.35 - 0.03, 0.06 + 0.03, 0.3);
        assert!(e.breach(&corner, r).is_some(), "42.4 mm from the edge");
        assert_eq!(e.breach(&corner, 0.040), None);
    }
}
