//! The CSV files of the hand-eye workflows: a header row, then one row a station, robot pose or point
//! pair, read by column name (other columns are ignored), every value checked with an error that names
//! the file, the line, the column and the text.

use handeye::Station;
use handeye::registration::Pair;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};

/// What is wrong with a CSV file: which file, and where in it.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("{}: cannot read: {reason}", path.display())]
    Read {
        path: PathBuf,
        reason: std::io::Error,
    },
    #[error("{}: empty file (expected a header row)", path.display())]
    Empty { path: PathBuf },
    #[error("{}: line {line}: {fields} fields, but the header has {columns} columns", path.display())]
    FieldCount {
        path: PathBuf,
        line: usize,
        fields: usize,
        columns: usize,
    },
    #[error("{}: missing column {column}", path.display())]
    MissingColumn { path: PathBuf, column: String },
    #[error("{}: line {line} (row {row}), column {column}: {text:?} is not a number", path.display())]
    NotANumber {
        path: PathBuf,
        line: usize,
        row: usize,
        column: String,
        text: String,
    },
    #[error("{}: line {line} (row {row}), column {column}: {text} is not finite", path.display())]
    NotFinite {
        path: PathBuf,
        line: usize,
        row: usize,
        column: String,
        text: String,
    },
    #[error(
        "{}: line {line} (row {row}), columns {prefix}_r00..{prefix}_r22: not a rotation \
         (max |R^T R - I| = {off:.2e}, det = {det:.6}); give the rotation row-major and orthonormal",
        path.display()
    )]
    NotARotation {
        path: PathBuf,
        line: usize,
        row: usize,
        prefix: String,
        off: f64,
        det: f64,
    },
    #[error("{}: row {row}, columns cam_sx..cam_sz: sigmas must be positive", path.display())]
    Sigmas { path: PathBuf, row: usize },
}

/// A CSV file with a header row, read by column name.
pub(super) struct Table {
    path: PathBuf,
    header: Vec<String>,
    /// `(line number, fields)` of every non-empty data row.
    rows: Vec<(usize, Vec<String>)>,
}

impl Table {
    pub(super) fn read(path: &Path) -> Result<Self, TableError> {
        let text = std::fs::read_to_string(path).map_err(|reason| TableError::Read {
            path: path.to_path_buf(),
            reason,
        })?;
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, head)) = lines.next() else {
            return Err(TableError::Empty {
                path: path.to_path_buf(),
            });
        };
        let split =
            |l: &str| -> Vec<String> { l.split(',').map(|f| f.trim().to_string()).collect() };
        let header = split(head);
        let mut rows = Vec::new();
        for (k, l) in lines {
            let fields = split(l);
            if fields.len() != header.len() {
                return Err(TableError::FieldCount {
                    path: path.to_path_buf(),
                    line: k + 1,
                    fields: fields.len(),
                    columns: header.len(),
                });
            }
            rows.push((k + 1, fields));
        }
        Ok(Self {
            path: path.to_path_buf(),
            header,
            rows,
        })
    }

    /// The number of data rows.
    pub(super) fn len(&self) -> usize {
        self.rows.len()
    }

    pub(super) fn has(&self, col: &str) -> bool {
        self.header.iter().any(|h| h == col)
    }

    fn column(&self, col: &str) -> Result<usize, TableError> {
        self.header
            .iter()
            .position(|h| h == col)
            .ok_or_else(|| TableError::MissingColumn {
                path: self.path.clone(),
                column: col.to_string(),
            })
    }

    /// The finite number in row `row` (0-based data row), column `col`.
    pub(super) fn value(&self, row: usize, col: &str) -> Result<f64, TableError> {
        let c = self.column(col)?;
        let (line, fields) = &self.rows[row];
        let text = &fields[c];
        let at = |text: &str| (self.path.clone(), *line, col.to_string(), text.to_string());
        let v: f64 = text.parse().map_err(|_| {
            let (path, line, column, text) = at(text);
            TableError::NotANumber {
                path,
                line,
                row,
                column,
                text,
            }
        })?;
        if !v.is_finite() {
            let (path, line, column, text) = at(text);
            return Err(TableError::NotFinite {
                path,
                line,
                row,
                column,
                text,
            });
        }
        Ok(v)
    }

    /// A vector from three columns.
    pub(super) fn vector(&self, row: usize, cols: [&str; 3]) -> Result<Vector3<f64>, TableError> {
        Ok(Vector3::new(
            self.value(row, cols[0])?,
            self.value(row, cols[1])?,
            self.value(row, cols[2])?,
        ))
    }

    /// The pose `prefix_r00 .. prefix_r22, prefix_tx .. prefix_tz` of a row; the rotation must be
    /// orthonormal with determinant +1 to 1e-6.
    pub(super) fn pose(&self, row: usize, prefix: &str) -> Result<Isometry3<f64>, TableError> {
        let mut r = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                r[(i, j)] = self.value(row, &format!("{prefix}_r{i}{j}"))?;
            }
        }
        let off = (r.transpose() * r - Matrix3::identity()).abs().max();
        let det = r.determinant();
        if off > 1e-6 || (det - 1.0).abs() > 1e-6 {
            return Err(TableError::NotARotation {
                path: self.path.clone(),
                line: self.rows[row].0,
                row,
                prefix: prefix.to_string(),
                off,
                det,
            });
        }
        let t = self.vector(
            row,
            [
                &format!("{prefix}_tx"),
                &format!("{prefix}_ty"),
                &format!("{prefix}_tz"),
            ]
            .map(|s| s.as_str()),
        )?;
        Ok(Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        ))
    }
}

/// Reads the stations of a CSV file: `g2b_r00 .. g2b_r22 g2b_tx g2b_ty g2b_tz` (gripper -> base,
/// rotation row-major, metres) and `t2c_r00 .. t2c_tz` (target -> camera).
pub fn read_stations(path: &Path) -> Result<Vec<Station>, TableError> {
    let table = Table::read(path)?;
    (0..table.len())
        .map(|row| {
            Ok(Station {
                gripper_to_base: table.pose(row, "g2b")?,
                target_to_camera: table.pose(row, "t2c")?,
            })
        })
        .collect()
}

/// Reads point pairs, `cam_x cam_y cam_z base_x base_y base_z` (metres), with per-point covariances
/// when `cam_sx, cam_sy, cam_sz` (1-sigma along the camera axes, metres) are all present.
pub fn read_pairs(path: &Path) -> Result<Vec<Pair>, TableError> {
    let table = Table::read(path)?;
    let weighted = ["cam_sx", "cam_sy", "cam_sz"].iter().all(|c| table.has(c));
    (0..table.len())
        .map(|row| {
            let camera_cov = if weighted {
                let s = table.vector(row, ["cam_sx", "cam_sy", "cam_sz"])?;
                if s.iter().any(|v| *v <= 0.0) {
                    return Err(TableError::Sigmas {
                        path: path.to_path_buf(),
                        row,
                    });
                }
                Some(Matrix3::from_diagonal(&s.component_mul(&s)))
            } else {
                None
            };
            Ok(Pair {
                camera: table.vector(row, ["cam_x", "cam_y", "cam_z"])?,
                base: table.vector(row, ["base_x", "base_y", "base_z"])?,
                camera_cov,
            })
        })
        .collect()
}
