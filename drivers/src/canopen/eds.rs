//! Electronic data sheets (CiA 306-1: INI files) read into an [`ObjectDictionary`].
//!
//! An object is a section named by its hexadecimal index (`[6064]`); a VAR (ObjectType 0x7) is its own
//! sub-index 0, an ARRAY (0x8) or RECORD (0x9) has its sub-indices in `[6064sub0]`, `[6064sub1]` ...
//! Numbers are hexadecimal with `0x`, octal with a leading `0`, decimal otherwise (CiA 306-1 §4.6.3);
//! `$NODEID` in a default value is the node id of the dictionary's node (§4.6.3.2). The objects CiA 301
//! makes mandatory (device type 0x1000, error register 0x1001, identity 0x1018, §7.5.2) and those the
//! file itself lists under `[MandatoryObjects]` must be present: a file without them is refused, naming
//! the object.

use super::NodeId;
use super::od::{Access, DataType, Entry, ObjectDictionary};
use std::collections::BTreeMap;
use std::path::Path;

/// What is wrong with an EDS file; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum EdsError {
    #[error("{file}: {source}")]
    Read {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}:{line}: {reason}")]
    Syntax {
        file: String,
        line: usize,
        reason: String,
    },
    #[error("{file}: [{section}] {key}={value:?}: {reason}")]
    Field {
        file: String,
        section: String,
        key: String,
        value: String,
        reason: &'static str,
    },
    #[error("{file}: [{section}] has no {key}")]
    Missing {
        file: String,
        section: String,
        key: &'static str,
    },
    #[error("{file}: mandatory object 0x{index:04X} ({what}) is missing")]
    MandatoryMissing {
        file: String,
        index: u16,
        what: &'static str,
    },
}

/// Sections by lower-case name, each with its keys by lower-case name.
type Ini = BTreeMap<String, BTreeMap<String, String>>;

fn parse_ini(file: &str, text: &str) -> Result<Ini, EdsError> {
    let mut ini = Ini::new();
    let mut current: Option<String> = None;
    for (n, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with(';') || line.starts_with('#') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[') {
            let name = name.strip_suffix(']').ok_or_else(|| EdsError::Syntax {
                file: file.into(),
                line: n + 1,
                reason: format!("section header {line:?} has no closing ]"),
            })?;
            let name = name.trim().to_ascii_lowercase();
            ini.entry(name.clone()).or_default();
            current = Some(name);
            continue;
        }
        let (key, value) = line.split_once('=').ok_or_else(|| EdsError::Syntax {
            file: file.into(),
            line: n + 1,
            reason: format!("{line:?} is neither a section nor key=value"),
        })?;
        let section = current.as_ref().ok_or_else(|| EdsError::Syntax {
            file: file.into(),
            line: n + 1,
            reason: "key before the first section".into(),
        })?;
        ini.get_mut(section)
            .expect("the current section exists")
            .insert(key.trim().to_ascii_lowercase(), value.trim().to_string());
    }
    Ok(ini)
}

/// An EDS integer: `0x` hex, leading-zero octal, or decimal, with an optional sign.
fn parse_int(s: &str) -> Option<i128> {
    let s = s.trim();
    let (neg, digits) = match s.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, s.strip_prefix('+').unwrap_or(s)),
    };
    let v = if let Some(hex) = digits
        .strip_prefix("0x")
        .or_else(|| digits.strip_prefix("0X"))
    {
        i128::from_str_radix(hex, 16).ok()?
    } else if digits.len() > 1 && digits.starts_with('0') {
        i128::from_str_radix(&digits[1..], 8).ok()?
    } else {
        digits.parse().ok()?
    };
    Some(if neg { -v } else { v })
}

/// A default value with `$NODEID` terms: a sum of integers and `$NODEID`.
fn parse_int_expr(s: &str, node: NodeId) -> Option<i128> {
    if !s.to_ascii_uppercase().contains("$NODEID") {
        return parse_int(s);
    }
    s.split('+')
        .map(|term| {
            let t = term.trim();
            if t.eq_ignore_ascii_case("$NODEID") {
                Some(i128::from(node.get()))
            } else {
                parse_int(t)
            }
        })
        .sum()
}

struct Reader<'a> {
    file: &'a str,
    ini: &'a Ini,
    node: NodeId,
}

impl Reader<'_> {
    fn field<'s>(&self, section: &'s str, key: &'static str) -> Option<&'s str>
    where
        Self: 's,
    {
        self.ini
            .get(section)
            .and_then(|s| s.get(&key.to_ascii_lowercase()))
            .map(String::as_str)
    }

    fn bad(&self, section: &str, key: &str, value: &str, reason: &'static str) -> EdsError {
        EdsError::Field {
            file: self.file.into(),
            section: section.into(),
            key: key.into(),
            value: value.into(),
            reason,
        }
    }

    fn required(&self, section: &str, key: &'static str) -> Result<&str, EdsError> {
        self.ini
            .get(section)
            .and_then(|s| s.get(&key.to_ascii_lowercase()))
            .map(String::as_str)
            .ok_or_else(|| EdsError::Missing {
                file: self.file.into(),
                section: section.into(),
                key,
            })
    }

    fn int(&self, section: &str, key: &'static str) -> Result<Option<i128>, EdsError> {
        match self
            .ini
            .get(section)
            .and_then(|s| s.get(&key.to_ascii_lowercase()))
        {
            None => Ok(None),
            Some(v) if v.is_empty() => Ok(None),
            Some(v) => parse_int(v)
                .map(Some)
                .ok_or_else(|| self.bad(section, key, v, "not a number")),
        }
    }

    fn entry(
        &self,
        section: &str,
        index: u16,
        sub: u8,
        parent: Option<&str>,
    ) -> Result<Entry, EdsError> {
        let name = self.required(section, "ParameterName")?.to_string();
        let code = self
            .int(section, "DataType")?
            .ok_or_else(|| EdsError::Missing {
                file: self.file.into(),
                section: section.into(),
                key: "DataType",
            })?;
        let dt_text = self.field(section, "DataType").unwrap_or_default();
        let data_type = u16::try_from(code)
            .ok()
            .and_then(DataType::from_code)
            .ok_or_else(|| self.bad(section, "DataType", dt_text, "unsupported data type"))?;
        let access_text = self.required(section, "AccessType")?;
        let access = match access_text.to_ascii_lowercase().as_str() {
            "ro" => Access::ReadOnly,
            "wo" => Access::WriteOnly,
            "rw" | "rww" | "rwr" => Access::ReadWrite,
            "const" => Access::Const,
            _ => {
                return Err(self.bad(
                    section,
                    "AccessType",
                    access_text,
                    "expected ro, wo, rw, rwr, rww or const",
                ));
            }
        };
        let pdo_mappable = match self.int(section, "PDOMapping")? {
            None | Some(0) => false,
            Some(1) => true,
            Some(_) => {
                let v = self.field(section, "PDOMapping").unwrap_or_default();
                return Err(self.bad(section, "PDOMapping", v, "expected 0 or 1"));
            }
        };
        let default_text = self.field(section, "DefaultValue").unwrap_or_default();
        let default = self.value(section, data_type, default_text)?;
        Ok(Entry {
            index,
            sub,
            name: match parent {
                Some(p) => format!("{p}: {name}"),
                None => name,
            },
            data_type,
            access,
            pdo_mappable,
            default,
        })
    }

    /// The bytes of a default value of `data_type`.
    fn value(&self, section: &str, data_type: DataType, text: &str) -> Result<Vec<u8>, EdsError> {
        let Some(size) = data_type.size() else {
            return Ok(match data_type {
                DataType::VisibleString => text.as_bytes().to_vec(),
                _ => (0..text.len() / 2)
                    .map(|i| u8::from_str_radix(&text[2 * i..2 * i + 2], 16))
                    .collect::<Result<_, _>>()
                    .map_err(|_| self.bad(section, "DefaultValue", text, "not hex bytes"))?,
            });
        };
        if text.is_empty() {
            return Ok(vec![0; size]);
        }
        if data_type == DataType::Real32 {
            let v: f32 = text
                .parse()
                .map_err(|_| self.bad(section, "DefaultValue", text, "not a number"))?;
            return Ok(v.to_le_bytes().to_vec());
        }
        let v = parse_int_expr(text, self.node)
            .ok_or_else(|| self.bad(section, "DefaultValue", text, "not a number"))?;
        let bits = 8 * size as u32;
        let (lo, hi) = if data_type.is_signed() {
            (-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1)
        } else if data_type == DataType::Boolean {
            (0, 1)
        } else {
            (0, (1i128 << bits) - 1)
        };
        if v < lo || v > hi {
            return Err(self.bad(
                section,
                "DefaultValue",
                text,
                "out of the data type's range",
            ));
        }
        Ok((v as u64).to_le_bytes()[..size].to_vec())
    }
}

/// CiA 301's mandatory objects (§7.5.2, Table 45 and the identity object since CiA 301 4.0).
const MANDATORY: [(u16, &str); 3] = [
    (0x1000, "device type"),
    (0x1001, "error register"),
    (0x1018, "identity object"),
];

/// Reads the EDS text of `file` for node `node`.
pub fn parse(file: &str, text: &str, node: NodeId) -> Result<ObjectDictionary, EdsError> {
    let ini = parse_ini(file, text)?;
    let reader = Reader {
        file,
        ini: &ini,
        node,
    };
    let mut od = ObjectDictionary::new(file);
    for section in ini.keys() {
        // Object sections are 4 hex digits, sub-index sections are handled with their parent.
        if section.len() != 4 || !section.bytes().all(|b| b.is_ascii_hexdigit()) {
            continue;
        }
        let index = u16::from_str_radix(section, 16).expect("four hex digits");
        let object_type = reader.int(section, "ObjectType")?.unwrap_or(0x7);
        match object_type {
            0x7 => od.insert(reader.entry(section, index, 0, None)?),
            0x8 | 0x9 => {
                let parent = reader.required(section, "ParameterName")?;
                let prefix = format!("{section}sub");
                let subs = ini
                    .keys()
                    .filter_map(|k| k.strip_prefix(&prefix).map(|s| (k, s)));
                for (key, sub) in subs {
                    let sub = u8::from_str_radix(sub, 16).map_err(|_| EdsError::Syntax {
                        file: file.into(),
                        line: 0,
                        reason: format!("section [{key}]: sub-index is not a hex byte"),
                    })?;
                    od.insert(reader.entry(key, index, sub, Some(parent))?);
                }
                if !od.has_object(index) {
                    return Err(EdsError::Missing {
                        file: file.into(),
                        section: section.clone(),
                        key: "sub-index sections",
                    });
                }
            }
            _ => {
                let v = reader.field(section, "ObjectType").unwrap_or_default();
                return Err(reader.bad(
                    section,
                    "ObjectType",
                    v,
                    "expected 0x7 (VAR), 0x8 (ARRAY) or 0x9 (RECORD)",
                ));
            }
        }
    }
    for (index, what) in MANDATORY {
        if !od.has_object(index) {
            return Err(EdsError::MandatoryMissing {
                file: file.into(),
                index,
                what,
            });
        }
    }
    if let Some(listed) = ini.get("mandatoryobjects") {
        for (key, value) in listed {
            if key == "supportedobjects" {
                continue;
            }
            let index = parse_int(value)
                .and_then(|v| u16::try_from(v).ok())
                .ok_or_else(|| reader.bad("MandatoryObjects", key, value, "not an object index"))?;
            if !od.has_object(index) {
                return Err(EdsError::MandatoryMissing {
                    file: file.into(),
                    index,
                    what: "listed under [MandatoryObjects]",
                });
            }
        }
    }
    Ok(od)
}

/// Reads an EDS file for node `node`.
pub fn read(path: &Path, node: NodeId) -> Result<ObjectDictionary, EdsError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| EdsError::Read {
        file: file.clone(),
        source,
    })?;
    parse(&file, &text, node)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DRIVE: &str = include_str!("../../eds/harvester_cia402_drive.eds");

    fn node(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    #[test]
    fn the_shipped_drive_eds_reads() {
        let od = parse("drive.eds", DRIVE, node(3)).unwrap();
        let dt = od.get(0x1000, 0).unwrap();
        assert_eq!(dt.default, 0x0002_0192u32.to_le_bytes());
        // $NODEID resolved: TPDO1's COB-ID is 0x180 + node.
        let cob = od.get(0x1800, 1).unwrap();
        assert_eq!(cob.default, (0x180u32 + 3).to_le_bytes());
        assert_eq!(
            cob.name,
            "TPDO1 communication parameter: COB-ID used by TPDO"
        );
        let pos = od.get(0x6064, 0).unwrap();
        assert_eq!(pos.data_type, DataType::Integer32);
        assert!(pos.pdo_mappable);
        assert_eq!(pos.access, Access::ReadOnly);
        assert_eq!(
            od.get(0x1008, 0).unwrap().default,
            b"harvester CiA 402 drive"
        );
        assert_eq!(od.describe(0x6041, 0), "0x6041:00 (Statusword)");
    }

    #[test]
    fn a_missing_mandatory_object_is_named() {
        let without: String = {
            let mut skip = false;
            DRIVE
                .lines()
                .filter(|l| {
                    if l.starts_with('[') {
                        skip = l.to_ascii_lowercase().starts_with("[1018");
                    }
                    !skip
                })
                .map(|l| format!("{l}\n"))
                .collect()
        };
        let err = parse("broken.eds", &without, node(1)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "broken.eds: mandatory object 0x1018 (identity object) is missing"
        );
    }

    #[test]
    fn bad_fields_are_named() {
        let text = "[1000]\nParameterName=Device type\nDataType=0x0007\nAccessType=ro\nDefaultValue=0x1FFFFFFFF\n";
        let err = parse("x.eds", text, node(1)).unwrap_err();
        assert_eq!(
            err.to_string(),
            "x.eds: [1000] DefaultValue=\"0x1FFFFFFFF\": out of the data type's range"
        );
        let text = "[1000]\nParameterName=Device type\nDataType=0x0007\nAccessType=rx\n";
        assert!(
            parse("x.eds", text, node(1))
                .unwrap_err()
                .to_string()
                .contains("AccessType=\"rx\"")
        );
        let text = "[1000]\nParameterName=Device type\nAccessType=ro\n";
        assert_eq!(
            parse("x.eds", text, node(1)).unwrap_err().to_string(),
            "x.eds: [1000] has no DataType"
        );
        assert!(matches!(
            parse("x.eds", "junk\n", node(1)),
            Err(EdsError::Syntax { line: 1, .. })
        ));
    }

    #[test]
    fn numbers_in_every_base() {
        assert_eq!(parse_int("0x1F"), Some(31));
        assert_eq!(parse_int("017"), Some(15));
        assert_eq!(parse_int("-12"), Some(-12));
        assert_eq!(parse_int("0"), Some(0));
        assert_eq!(parse_int_expr("$NODEID+0x200", node(5)), Some(0x205));
        assert_eq!(parse_int_expr("0x600 + $nodeid", node(5)), Some(0x605));
        assert_eq!(parse_int("zz"), None);
    }
}
