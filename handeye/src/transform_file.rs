//! The hand-eye transform file: what `harvester calibrate handeye --out` and `calibrate points --out`
//! write and `harvester probe-touch report --transform` reads.
//!
//! One JSON object; `R` is the rotation matrix row by row and `t` the translation in metres, so that a
//! point maps as `p_to = R p_from + t` (the homogeneous transform of the Camellia paper, 004, Eq. 7):
//!
//! ```json
//! {"from": "camera", "to": "base", "method": "points",
//!  "R": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "t": [0.4, -0.1, 0.9]}
//! ```
//!
//! `method` (what made the transform) may be left out; every other field must be there and no other
//! may. `from` and `to` are checked against the frames of the [`Transform`] type the reader asks for,
//! so that a camera -> base file is never applied as camera -> flange, nor the other way round. The
//! flange is written `gripper`, as OpenCV's `calibrateHandEye` (`cam2gripper`) and
//! [`Mode::result_frame`](crate::Mode::result_frame) name it, and read as `gripper` or `flange`.
//!
//! Every refusal is one line naming the file, the field and the value.

use crate::frames::{Base, Camera, Flange, Frame, Transform};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::fmt;
use std::io::Read;
use std::path::Path;

/// A frame as the file names it: the first name is written, any of them is read.
pub trait FileFrame: Frame {
    const FILE_NAMES: &'static [&'static str];
}

impl FileFrame for Camera {
    const FILE_NAMES: &'static [&'static str] = &["camera"];
}

impl FileFrame for Flange {
    const FILE_NAMES: &'static [&'static str] = &["gripper", "flange"];
}

impl FileFrame for Base {
    const FILE_NAMES: &'static [&'static str] = &["base"];
}

/// The fields of the file.
const FIELDS: [&str; 5] = ["from", "to", "method", "R", "t"];

/// A transform file is a few hundred bytes; anything much larger is not one, and is not read whole.
const MAX_FILE_BYTES: u64 = 64 * 1024;

/// How far `R` may be from a rotation (`max |R^T R - I|` and `|det R - 1|`): six decimals, what a
/// person copying a matrix by hand keeps, far below any calibration's error.
const ROTATION_TOLERANCE: f64 = 1e-6;

/// Values in messages are cut to this many characters, so that a message stays one readable line.
const MAX_VALUE_CHARS: usize = 60;

/// Why a transform file cannot be read or written.
#[derive(Debug)]
pub enum TransformFileError {
    Read {
        file: String,
        reason: std::io::Error,
    },
    Write {
        file: String,
        reason: std::io::Error,
    },
    /// Not a JSON object.
    Syntax { file: String, message: String },
    /// A field missing, unknown or with a value that is not allowed.
    Field {
        file: String,
        field: String,
        value: String,
        why: String,
    },
}

impl fmt::Display for TransformFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Read { file, reason } => write!(f, "{file}: cannot read: {reason}"),
            Self::Write { file, reason } => write!(f, "{file}: cannot write: {reason}"),
            Self::Syntax { file, message } => write!(f, "{file}: not a transform file: {message}"),
            Self::Field {
                file,
                field,
                value,
                why,
            } => write!(f, "{file}: field {field}: {value}: {why}"),
        }
    }
}

impl std::error::Error for TransformFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Read { reason, .. } | Self::Write { reason, .. } => Some(reason),
            _ => None,
        }
    }
}

/// `{"R": rows, "t": [x, y, z]}`: the pose part of the file, also how the CLIs print a pose.
pub fn pose_value(iso: &Isometry3<f64>) -> Value {
    let r = iso.rotation.to_rotation_matrix().into_inner();
    let rows: Vec<Vec<f64>> = r
        .row_iter()
        .map(|row| row.iter().copied().collect())
        .collect();
    let v = iso.translation.vector;
    json!({"R": rows, "t": [v.x, v.y, v.z]})
}

/// The file's object for `t`, `method` included when given.
pub fn to_value<From: FileFrame, To: FileFrame>(
    t: &Transform<From, To>,
    method: Option<&str>,
) -> Value {
    let mut j = pose_value(t.isometry());
    j["from"] = json!(From::FILE_NAMES[0]);
    j["to"] = json!(To::FILE_NAMES[0]);
    if let Some(m) = method {
        j["method"] = json!(m);
    }
    j
}

/// The file's text for `t`, checked by reading it back: a transform that could not be read (one not
/// finite, which JSON would write as `null`) is refused under the name `file`.
pub fn render<From: FileFrame, To: FileFrame>(
    t: &Transform<From, To>,
    method: &str,
    file: &str,
) -> Result<String, TransformFileError> {
    let text = format!("{:#}\n", to_value(t, Some(method)));
    parse::<From, To>(&text, file)?;
    Ok(text)
}

/// Writes `t` to `path` ([`render`]).
pub fn write<From: FileFrame, To: FileFrame>(
    path: &Path,
    t: &Transform<From, To>,
    method: &str,
) -> Result<(), TransformFileError> {
    let file = path.display().to_string();
    let text = render(t, method, &file)?;
    std::fs::write(path, text).map_err(|reason| TransformFileError::Write { file, reason })
}

/// Reads a `From -> To` transform from `path`.
pub fn read<From: FileFrame, To: FileFrame>(
    path: &Path,
) -> Result<Transform<From, To>, TransformFileError> {
    let file = path.display().to_string();
    let read_error = |reason| TransformFileError::Read {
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
        return Err(TransformFileError::Syntax {
            file,
            message: format!(
                "larger than {MAX_FILE_BYTES} bytes (a transform file is a few hundred)"
            ),
        });
    }
    parse(&text, &file)
}

/// Reads a `From -> To` transform from the text of a file called `file` (for messages).
pub fn parse<From: FileFrame, To: FileFrame>(
    text: &str,
    file: &str,
) -> Result<Transform<From, To>, TransformFileError> {
    let syntax = |message: String| TransformFileError::Syntax {
        file: file.to_string(),
        message,
    };
    let invalid = |field: &str, value: &Value, why: String| TransformFileError::Field {
        file: file.to_string(),
        field: field.to_string(),
        value: shown(value),
        why,
    };
    let missing = |field: &str, why: &str| TransformFileError::Field {
        file: file.to_string(),
        field: field.to_string(),
        value: "missing".to_string(),
        why: why.to_string(),
    };
    let j: Value = serde_json::from_str(text).map_err(|e| syntax(e.to_string()))?;
    let Value::Object(j) = j else {
        return Err(syntax(format!("{} is not a JSON object", shown(&j))));
    };
    if let Some((k, v)) = j.iter().find(|(k, _)| !FIELDS.contains(&k.as_str())) {
        return Err(invalid(
            k,
            v,
            format!("unknown field (the fields are {})", FIELDS.join(", ")),
        ));
    }
    let frame = |field: &str, names: &[&str], from: &str, to: &str| {
        let v = j
            .get(field)
            .ok_or_else(|| missing(field, &format!("expected {:?}", names[0])))?;
        if v.as_str().is_some_and(|s| names.contains(&s)) {
            Ok(())
        } else {
            Err(invalid(
                field,
                v,
                format!(
                    "this file does not hold a {from} -> {to} transform (expected {})",
                    names
                        .iter()
                        .map(|n| format!("{n:?}"))
                        .collect::<Vec<_>>()
                        .join(" or ")
                ),
            ))
        }
    };
    let (from, to) = (From::FILE_NAMES[0], To::FILE_NAMES[0]);
    frame("from", From::FILE_NAMES, from, to)?;
    frame("to", To::FILE_NAMES, from, to)?;
    if let Some(m) = j.get("method")
        && !m.is_string()
    {
        return Err(invalid("method", m, "must be a string".to_string()));
    }
    let number = |v: &Value, field: &str| -> Result<f64, TransformFileError> {
        v.as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| invalid(field, v, "not a finite number".to_string()))
    };
    let three = |v: &Value, field: &str| -> Result<[f64; 3], TransformFileError> {
        match v.as_array().map(Vec::as_slice) {
            Some([a, b, c]) => Ok([
                number(a, &format!("{field}[0]"))?,
                number(b, &format!("{field}[1]"))?,
                number(c, &format!("{field}[2]"))?,
            ]),
            _ => Err(invalid(field, v, "expected 3 numbers".to_string())),
        }
    };
    let rv = j
        .get("R")
        .ok_or_else(|| missing("R", "expected 3 rows of 3 numbers"))?;
    let rows = match rv.as_array().map(Vec::as_slice) {
        Some([a, b, c]) => [three(a, "R[0]")?, three(b, "R[1]")?, three(c, "R[2]")?],
        _ => return Err(invalid("R", rv, "expected 3 rows of 3 numbers".to_string())),
    };
    let r = Matrix3::from_fn(|i, k| rows[i][k]);
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if off > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(invalid(
            "R",
            rv,
            format!("not a rotation (max |R^T R - I| = {off:.2e}, det R = {det:.6})"),
        ));
    }
    let tv = j
        .get("t")
        .ok_or_else(|| missing("t", "expected 3 numbers (metres)"))?;
    let t = Vector3::from(three(tv, "t")?);
    Ok(Transform::from_isometry(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    )))
}

/// A value as a message shows it: compact JSON, cut to [`MAX_VALUE_CHARS`].
fn shown(v: &Value) -> String {
    let s = v.to_string();
    match s.char_indices().nth(MAX_VALUE_CHARS) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Transform<Camera, Base> {
        Transform::from_isometry(Isometry3::new(
            Vector3::new(0.41, -0.12, 0.93),
            Vector3::new(0.3, -1.1, 0.2),
        ))
    }

    /// The error of `text` read as camera -> base, as one line.
    fn refusal(text: &str) -> String {
        let e = parse::<Camera, Base>(text, "x.json")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x.json: ") && !e.contains('\n'), "{e}");
        e
    }

    fn max_diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        let dr = (a.rotation.to_rotation_matrix().into_inner()
            - b.rotation.to_rotation_matrix().into_inner())
        .abs()
        .max();
        dr.max((a.translation.vector - b.translation.vector).abs().max())
    }

    #[test]
    fn a_written_file_reads_back_as_the_same_transform() {
        let dir = std::env::temp_dir().join(format!("handeye-tf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cam2base.json");
        let t = sample();
        write(&path, &t, "points").unwrap();
        let back = read::<Camera, Base>(&path).unwrap();
        assert!(max_diff(back.isometry(), t.isometry()) < 1e-14);
        let j: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(
            (j["from"].as_str(), j["to"].as_str()),
            (Some("camera"), Some("base"))
        );
        assert_eq!(j["method"], "points");
        let flange = Transform::<Camera, Flange>::from_isometry(*t.isometry());
        write(&path, &flange, "nls").unwrap();
        let j: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(j["to"], "gripper");
        let back = read::<Camera, Flange>(&path).unwrap();
        assert!(max_diff(back.isometry(), t.isometry()) < 1e-14);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_layout_written_before_this_module_still_reads() {
        // As `calibrate handeye --mode eye-in-hand --out` wrote it (keys sorted, to = gripper), and a
        // hand-written one without `method` that says `flange`.
        let old = r#"{"R": [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                      "from": "camera", "method": "tsai", "t": [0.01, -0.07, 0.03], "to": "gripper"}"#;
        let t = parse::<Camera, Flange>(old, "old.json").unwrap();
        let p = t.isometry() * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!((p.coords - Vector3::new(0.01, 0.93, 0.03)).norm() < 1e-12);
        let hand =
            r#"{"from": "camera", "to": "flange", "R": [[1,0,0],[0,1,0],[0,0,1]], "t": [0,0,0.1]}"#;
        let t = parse::<Camera, Flange>(hand, "hand.json").unwrap();
        assert_eq!(t.isometry().translation.vector, Vector3::new(0.0, 0.0, 0.1));
    }

    #[test]
    fn a_file_of_other_frames_is_refused_naming_the_field() {
        let text = render(&sample(), "points", "mem").unwrap();
        let e = parse::<Camera, Flange>(&text, "cam2base.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cam2base.json: field to: \"base\": ") && e.contains("camera -> gripper"),
            "{e}"
        );
        let e = refusal(&text.replace("\"camera\"", "\"flange\""));
        assert!(e.contains("field from: \"flange\""), "{e}");
        let e = refusal(&text.replace("\"to\": \"base\"", "\"to\": 3"));
        assert!(e.contains("field to: 3: "), "{e}");
    }

    #[test]
    fn missing_unknown_and_bad_fields_are_named_with_their_value() {
        let good = render(&sample(), "points", "mem").unwrap();
        let j: Value = serde_json::from_str(&good).unwrap();
        let without = |k: &str| {
            let mut m = j.as_object().unwrap().clone();
            m.remove(k);
            Value::Object(m).to_string()
        };
        let with = |k: &str, v: Value| {
            let mut m = j.clone();
            m[k] = v;
            m.to_string()
        };
        for k in ["from", "to", "R", "t"] {
            let e = refusal(&without(k));
            assert!(e.contains(&format!("field {k}: missing: ")), "{e}");
        }
        // `method` is optional.
        parse::<Camera, Base>(&without("method"), "x.json").unwrap();
        let e = refusal(&with("T", json!([0, 0, 0])));
        assert!(e.contains("field T: [0,0,0]: unknown field"), "{e}");
        let e = refusal(&with("method", json!(7)));
        assert!(e.contains("field method: 7: must be a string"), "{e}");
        let e = refusal(&with("t", json!([0.1, "x", 0.3])));
        assert!(e.contains("field t[1]: \"x\": not a finite number"), "{e}");
        let e = refusal(&with("t", json!([0.1, 0.2])));
        assert!(e.contains("field t: [0.1,0.2]: expected 3 numbers"), "{e}");
        let e = refusal(&with("R", json!([[1, 0, 0], [0, 1, 0], [0, 0, null]])));
        assert!(
            e.contains("field R[2][2]: null: not a finite number"),
            "{e}"
        );
        let e = refusal(&with("R", json!([[1, 0, 0], [0, 1, 0]])));
        assert!(
            e.contains("field R: [[1,0,0],[0,1,0]]: expected 3 rows"),
            "{e}"
        );
        // A mirror and a scaled matrix are not rotations.
        let e = refusal(&with("R", json!([[1, 0, 0], [0, 1, 0], [0, 0, -1]])));
        assert!(e.contains("field R: ") && e.contains("det R = -1"), "{e}");
        let e = refusal(&with("R", json!([[1.01, 0, 0], [0, 1, 0], [0, 0, 1]])));
        assert!(e.contains("not a rotation"), "{e}");
        let e = refusal(&with("t", json!("a very long string value ".repeat(10))));
        assert!(
            e.contains("...: expected 3 numbers") && e.len() < 200,
            "{e}"
        );
    }

    #[test]
    fn not_json_unreadable_and_unwritable_files_are_refused() {
        let e = refusal("{\"from\": ");
        assert!(e.starts_with("x.json: not a transform file: "), "{e}");
        let e = refusal("[1, 2]");
        assert!(e.contains("[1,2] is not a JSON object"), "{e}");
        let missing = Path::new("/nonexistent/handeye/x.json");
        let e = read::<Camera, Base>(missing).unwrap_err().to_string();
        assert!(
            e.starts_with("/nonexistent/handeye/x.json: cannot read"),
            "{e}"
        );
        let e = write(missing, &sample(), "points").unwrap_err().to_string();
        assert!(
            e.starts_with("/nonexistent/handeye/x.json: cannot write"),
            "{e}"
        );
    }

    #[test]
    fn a_transform_that_could_not_be_read_back_is_not_written() {
        let nan =
            Transform::<Camera, Base>::from_isometry(Isometry3::translation(0.1, f64::NAN, 0.2));
        let e = render(&nan, "points", "out.json").unwrap_err().to_string();
        assert!(e.starts_with("out.json: field t[1]: null: "), "{e}");
    }

    #[test]
    fn an_oversized_file_is_not_read_whole() {
        let dir = std::env::temp_dir().join(format!("handeye-tf-big-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("big.json");
        std::fs::write(&path, " ".repeat(MAX_FILE_BYTES as usize + 1)).unwrap();
        let e = read::<Camera, Base>(&path).unwrap_err().to_string();
        assert!(e.contains("larger than 65536 bytes"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
