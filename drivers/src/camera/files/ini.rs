//! A minimal INI reader (sections, `key=value`, `#`/`;` comments, case-insensitive names), enough for
//! the ZED factory files.

use super::FileError;
use std::collections::BTreeMap;
use std::path::Path;

/// Sections by upper-cased name, each with its keys upper-cased.
#[derive(Debug, Default)]
pub struct Ini {
    pub sections: BTreeMap<String, BTreeMap<String, String>>,
}

impl Ini {
    pub fn parse(path: &Path, text: &str) -> Result<Self, FileError> {
        let mut ini = Ini::default();
        let mut current: Option<String> = None;
        for (n, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
                continue;
            }
            if let Some(rest) = line.strip_prefix('[') {
                let name = rest.strip_suffix(']').ok_or_else(|| {
                    FileError::new(path, format!("line {}: unterminated section header", n + 1))
                })?;
                let name = name.trim().to_ascii_uppercase();
                ini.sections.entry(name.clone()).or_default();
                current = Some(name);
                continue;
            }
            let Some((k, v)) = line.split_once('=') else {
                return Err(FileError::new(
                    path,
                    format!("line {}: expected key=value, found {line:?}", n + 1),
                ));
            };
            let section = current.as_ref().ok_or_else(|| {
                FileError::new(path, format!("line {}: key before any [section]", n + 1))
            })?;
            ini.sections
                .entry(section.clone())
                .or_default()
                .insert(k.trim().to_ascii_uppercase(), v.trim().to_string());
        }
        Ok(ini)
    }

    /// A number in `[section] key`: `Ok(None)` when absent, an error when it is not a number.
    pub fn number(&self, path: &Path, section: &str, key: &str) -> Result<Option<f64>, FileError> {
        let Some(v) = self.sections.get(section).and_then(|s| s.get(key)) else {
            return Ok(None);
        };
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| FileError::new(path, format!("[{section}] {key}={v:?} is not a number")))
    }
}
