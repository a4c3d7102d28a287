//! `harvester probe-touch report`: the Camellia paper's probe-touch accuracy test (004, section 3.2).
//!
//! Marked points are measured by the camera and touched by a probe on the arm; each camera point is
//! converted to the base frame with the hand-eye transform (the homogeneous transform of the paper's
//! Eq. 7, applied camera -> base) and compared with the touched point: dX, dY, dZ and
//! dE = sqrt(dX^2 + dY^2 + dZ^2) (Eq. 6) per point, and the mean, max, min and standard deviation of
//! their absolute values, as the paper tabulates them. `--plot FILE.svg` draws dE against depth (a
//! plain SVG written here: one scatter does not need a plotting library).
//!
//! `--pairs` has the columns of `harvester calibrate points` (`cam_x cam_y cam_z base_x base_y base_z`,
//! metres); `--transform` is a camera -> base file as `calibrate points --out` or `calibrate handeye
//! --mode eye-to-hand --out` write it (`{"R": [[..], [..], [..]], "t": [x, y, z]}`, metres).

use crate::cli::handeye::read_pairs;
use anyhow::{Context, bail};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct ProbeTouchArgs {
    #[command(subcommand)]
    pub command: ProbeTouchCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum ProbeTouchCmd {
    /// Per-point dX, dY, dZ, dE of camera points converted to the base against touched points.
    Report(ReportArgs),
}

#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// Pairs CSV: cam_x, cam_y, cam_z, base_x, base_y, base_z (metres).
    #[arg(long)]
    pub pairs: PathBuf,
    /// Camera -> base transform file (JSON with R and t, metres).
    #[arg(long)]
    pub transform: PathBuf,
    /// Write a plot of dE against depth (SVG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ProbeTouchArgs) -> anyhow::Result<()> {
    match args.command {
        ProbeTouchCmd::Report(a) => report(&a),
    }
}

/// Reads a camera -> base transform file.
fn read_transform(path: &Path) -> anyhow::Result<Isometry3<f64>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let j: Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    if let Some(to) = j.get("to").and_then(Value::as_str)
        && to != "base"
    {
        bail!(
            "{}: field to: {to:?}: the transform must be camera -> base (an eye-in-hand result is camera -> \
             gripper and needs the flange pose of the test)",
            path.display()
        );
    }
    let num = |v: &Value, field: &str| -> anyhow::Result<f64> {
        v.as_f64().filter(|x| x.is_finite()).with_context(|| {
            format!(
                "{}: field {field}: {v} is not a finite number",
                path.display()
            )
        })
    };
    let rows = j
        .get("R")
        .and_then(Value::as_array)
        .filter(|r| r.len() == 3)
        .with_context(|| format!("{}: field R: expected 3 rows of 3 numbers", path.display()))?;
    let mut r = Matrix3::zeros();
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|r| r.len() == 3)
            .with_context(|| format!("{}: field R[{i}]: expected 3 numbers", path.display()))?;
        for (k, v) in row.iter().enumerate() {
            r[(i, k)] = num(v, &format!("R[{i}][{k}]"))?;
        }
    }
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if off > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
        bail!(
            "{}: field R: not a rotation (max |R^T R - I| = {off:.2e})",
            path.display()
        );
    }
    let t = j
        .get("t")
        .and_then(Value::as_array)
        .filter(|t| t.len() == 3)
        .with_context(|| format!("{}: field t: expected 3 numbers", path.display()))?;
    let t = Vector3::new(
        num(&t[0], "t[0]")?,
        num(&t[1], "t[1]")?,
        num(&t[2], "t[2]")?,
    );
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    ))
}

/// Mean, max, min and sample standard deviation.
fn stats(v: &[f64]) -> Value {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    json!({
        "mean": mean,
        "max": v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        "min": v.iter().cloned().fold(f64::INFINITY, f64::min),
        "std": var.sqrt(),
    })
}

fn report(args: &ReportArgs) -> anyhow::Result<()> {
    let pairs = read_pairs(&args.pairs)?;
    if pairs.is_empty() {
        bail!("{}: no rows", args.pairs.display());
    }
    let t = read_transform(&args.transform)?;
    // (depth mm, dX, dY, dZ mm): measured (converted) minus touched.
    let rows: Vec<(f64, Vector3<f64>)> = pairs
        .iter()
        .map(|p| {
            (
                p.camera.z * 1e3,
                ((t * Point3::from(p.camera)).coords - p.base) * 1e3,
            )
        })
        .collect();
    let abs = |k: usize| -> Vec<f64> { rows.iter().map(|(_, d)| d[k].abs()).collect() };
    let de: Vec<f64> = rows.iter().map(|(_, d)| d.norm()).collect();
    let bias = rows.iter().map(|(_, d)| *d).sum::<Vector3<f64>>() / rows.len() as f64;
    if let Some(plot) = &args.plot {
        let depth: Vec<f64> = rows.iter().map(|(z, _)| *z).collect();
        std::fs::write(plot, svg(&depth, &de))
            .with_context(|| format!("{}: cannot write", plot.display()))?;
        eprintln!("wrote {}", plot.display());
    }
    if args.json {
        let per_point: Vec<Value> = rows
            .iter()
            .enumerate()
            .map(|(i, (z, d))| {
                json!({"index": i, "depth_mm": z, "dx_mm": d.x, "dy_mm": d.y, "dz_mm": d.z, "de_mm": d.norm()})
            })
            .collect();
        let j = json!({
            "pairs": rows.len(),
            "per_point": per_point,
            "stats_abs_mm": {"dx": stats(&abs(0)), "dy": stats(&abs(1)), "dz": stats(&abs(2)), "de": stats(&de)},
            "bias_mm": [bias.x, bias.y, bias.z],
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!("point  depth_mm    dX_mm    dY_mm    dZ_mm    dE_mm");
    for (i, (z, d)) in rows.iter().enumerate() {
        println!(
            "{i:>5}  {z:>8.1}  {:>7.3}  {:>7.3}  {:>7.3}  {:>7.3}",
            d.x,
            d.y,
            d.z,
            d.norm()
        );
    }
    println!("|error|      mean      max      min      std");
    for (name, v) in [
        ("dX", abs(0)),
        ("dY", abs(1)),
        ("dZ", abs(2)),
        ("dE", de.clone()),
    ] {
        let s = stats(&v);
        println!(
            "{name:>7}  {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
            s["mean"].as_f64().unwrap_or(0.0),
            s["max"].as_f64().unwrap_or(0.0),
            s["min"].as_f64().unwrap_or(0.0),
            s["std"].as_f64().unwrap_or(0.0)
        );
    }
    println!(
        "bias (mean signed error) [{:.3}, {:.3}, {:.3}] mm",
        bias.x, bias.y, bias.z
    );
    Ok(())
}

/// A scatter of dE (mm) against depth (mm) with labelled axes.
fn svg(depth: &[f64], de: &[f64]) -> String {
    let (w, h, m) = (640.0, 400.0, 60.0);
    let (zmin, zmax) = (
        depth.iter().cloned().fold(f64::INFINITY, f64::min),
        depth.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    );
    let zspan = (zmax - zmin).max(1.0);
    let (z0, z1) = (zmin - 0.05 * zspan, zmax + 0.05 * zspan);
    let emax = de.iter().cloned().fold(0.0, f64::max).max(1e-3) * 1.1;
    let x = |z: f64| m + (z - z0) / (z1 - z0) * (w - 2.0 * m);
    let y = |e: f64| h - m - e / emax * (h - 2.0 * m);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<path d="M{m} {m} V{} H{}" fill="none" stroke="black"/>"#,
        h - m,
        w - m
    );
    for k in 0..=4 {
        let z = z0 + (z1 - z0) * k as f64 / 4.0;
        let e = emax * k as f64 / 4.0;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{z:.0}</text>"#,
            x(z),
            h - m + 18.0
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{e:.2}</text>"#,
            m - 6.0,
            y(e) + 4.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">depth (mm)</text>"#,
        w / 2.0,
        h - 15.0
    );
    let _ = writeln!(
        s,
        r#"<text x="15" y="{:.1}" text-anchor="middle" transform="rotate(-90 15 {:.1})">dE (mm)</text>"#,
        h / 2.0,
        h / 2.0
    );
    for (z, e) in depth.iter().zip(de) {
        let _ = writeln!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="steelblue"/>"#,
            x(*z),
            y(*e)
        );
    }
    s.push_str("</svg>\n");
    s
}
