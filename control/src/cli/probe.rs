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
//! metres); `--transform` is a camera -> base file of [`handeye::transform_file`], as `calibrate points
//! --out` or `calibrate handeye --mode eye-to-hand --out` write it; a camera -> gripper file is refused.

use crate::handeye_session::table::read_pairs;
use anyhow::{Context, bail};
use handeye::transform_file;
use handeye::{Base, Camera, Point};
use nalgebra::{Point3, Vector3};
use serde_json::{Value, json};
use std::fmt::Write as _;
use std::path::PathBuf;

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
    /// Camera -> base transform file (JSON: from, to, R, t in metres; see `calibrate points --out`).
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
    let t = transform_file::read::<Camera, Base>(&args.transform)?;
    // (depth mm, dX, dY, dZ mm): measured (converted) minus touched.
    let rows: Vec<(f64, Vector3<f64>)> = pairs
        .iter()
        .map(|p| {
            let measured = t.apply(&Point::<Camera>::from_point(Point3::from(p.camera)));
            (p.camera.z * 1e3, (measured.coords() - p.base) * 1e3)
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
