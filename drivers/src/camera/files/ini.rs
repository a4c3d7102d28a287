//! A minimal INI reader (sections, `key=value`, `#`/`;` comments, case-insensitive names), enough for
//! the ZED factory files.

use super::FileError;
use std::collections::BTreeMap;
use std::path::Path;

/// Sections by upper-cased name, each with its keys upper-cased.
#[derive(Debug, Default)]
pub struct Ini {
    pub sections: BTreeMap<String, BTreeMap<String, String>>,
    /// The `(section, key)` on the file's last line when that line has no line end: a file cut
    /// short there reads as a valid but wrong number (`fx=701.88` cut to `fx=70`), so reading it is
    /// an error.
    unterminated: Option<(String, String)>,
}

impl Ini {
    pub fn parse(path: &Path, text: &str) -> Result<Self, FileError> {
        let mut ini = Ini::default();
        let mut current: Option<String> = None;
        let last = text.lines().count().saturating_sub(1);
        let cut = !text.is_empty() && !text.ends_with('\n');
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
            let key = k.trim().to_ascii_uppercase();
            if cut && n == last {
                ini.unterminated = Some((section.clone(), key.clone()));
            }
            ini.sections
                .entry(section.clone())
                .or_default()
                .insert(key, v.trim().to_string());
        }
        Ok(ini)
    }

    /// A number in `[section] key`: `Ok(None)` when absent, an error when it is not a number or
    /// ends the file without a line end (see [`Ini::unterminated`]).
    pub fn number(&self, path: &Path, section: &str, key: &str) -> Result<Option<f64>, FileError> {
        let Some(v) = self.sections.get(section).and_then(|s| s.get(key)) else {
            return Ok(None);
        };
        if self
            .unterminated
            .as_ref()
            .is_some_and(|(s, k)| s == section && k == key)
        {
            return Err(FileError::new(
                path,
                format!(
                    "[{section}] {key}={v:?} is the last line and has no line end: the file looks \
                     truncated (add a line end if it is complete)"
                ),
            ));
        }
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| FileError::new(path, format!("[{section}] {key}={v:?} is not a number")))
    }
}
