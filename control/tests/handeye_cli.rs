//! `harvester calibrate handeye`, `calibrate points` and `probe-touch report` end to end: the binary on
//! CSV files written from the OpenCV reference fixture of the `handeye` crate, and its errors on bad
//! input.

mod common;

use common::{harvester, isometry_from_json, pose_cells};
use nalgebra::{Isometry3, Point3, Vector3};
use serde_json::Value;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-handeye-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn reference() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../handeye/tests/data/handeye_opencv_reference.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn case(name: &str) -> Value {
    reference()["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap()
        .clone()
}

fn header() -> String {
    let mut cols = vec!["note".to_string()];
    for p in ["g2b", "t2c"] {
        for i in 0..3 {
            for j in 0..3 {
                cols.push(format!("{p}_r{i}{j}"));
            }
        }
        for a in ["tx", "ty", "tz"] {
            cols.push(format!("{p}_{a}"));
        }
    }
    cols.join(",")
}

/// A stations CSV (with an extra, ignored first column) from `(g2b, t2c)` pairs.
fn stations_csv(name: &str, stations: &[(Isometry3<f64>, Isometry3<f64>)]) -> PathBuf {
    let mut text = header() + "\n";
    for (k, (g, c)) in stations.iter().enumerate() {
        let mut row = vec![format!("pose{k}")];
        row.extend(pose_cells(g));
        row.extend(pose_cells(c));
        text += &(row.join(",") + "\n");
    }
    let path = tmp(name);
    // Tests run in parallel and several write the same fixture: write aside, then rename, so that no
    // reader ever sees a half-written file.
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let aside = tmp(&format!("{name}.{n}.tmp"));
    std::fs::write(&aside, text).unwrap();
    std::fs::rename(&aside, &path).unwrap();
    path
}

fn fixture_csv(case_name: &str) -> PathBuf {
    let c = case(case_name);
    let st: Vec<_> = c["stations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (isometry_from_json(&s["g2b"]), isometry_from_json(&s["t2c"])))
        .collect();
    stations_csv(&format!("{case_name}.csv"), &st)
}

fn json_ok(args: &[&str]) -> Value {
    let out = harvester(args);
    assert!(
        out.status.success(),
        "harvester {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn fails(args: &[&str]) -> String {
    let out = harvester(args);
    assert!(!out.status.success(), "harvester {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn max_diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let dr = (a.rotation.to_rotation_matrix().into_inner()
        - b.rotation.to_rotation_matrix().into_inner())
    .abs()
    .max();
    dr.max((a.translation.vector - b.translation.vector).abs().max())
}

#[test]
fn every_method_agrees_with_opencv_through_the_cli_in_both_modes() {
    for (name, mode) in [
        ("eye_in_hand", "eye-in-hand"),
        ("eye_to_hand", "eye-to-hand"),
    ] {
        let csv = fixture_csv(name);
        let c = case(name);
        for m in [
            "tsai",
            "park",
            "horaud",
            "andreff",
            "daniilidis",
            "shah",
            "li",
            "nls",
        ] {
            let j = json_ok(&[
                "calibrate",
                "handeye",
                "--stations",
                csv.to_str().unwrap(),
                "--mode",
                mode,
                "--method",
                m,
                "--json",
            ]);
            assert_eq!(j["method"], m);
            assert_eq!(j["degenerate"], false);
            assert_eq!(j["per_station"].as_array().unwrap().len(), 10);
            assert_eq!(j["rejected_stations"].as_array().unwrap().len(), 0);
            let reference = if m == "nls" {
                &c["truth"]["X"]
            } else {
                &c["opencv"][m]["X"]
            };
            let d = max_diff(&isometry_from_json(&j["X"]), &isometry_from_json(reference));
            assert!(d < 1e-6, "{name} {m}: {d:e}");
            if m == "nls" {
                let e = j["point_error_95_mm"].as_f64().unwrap();
                assert!(e < 1e-3, "noise-free 95 % point error {e} mm");
                assert_eq!(j["go"], true);
            } else {
                assert!(j["point_error_95_mm"].is_null());
            }
        }
    }
}

#[test]
fn the_text_report_and_the_transform_file() {
    let csv = fixture_csv("eye_to_hand");
    let out_file = tmp("cam2base.json");
    let out = harvester(&[
        "calibrate",
        "handeye",
        "--stations",
        csv.to_str().unwrap(),
        "--mode",
        "eye-to-hand",
        "--out",
        out_file.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("X (camera -> base)"), "{text}");
    assert!(text.contains("GO"), "{text}");
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
    assert_eq!(written["to"], "base");
    let d = max_diff(
        &isometry_from_json(&written),
        &isometry_from_json(&case("eye_to_hand")["truth"]["X"]),
    );
    assert!(d < 1e-6, "{d:e}");
}

#[test]
fn parallel_rotation_axes_are_refused_with_the_fix() {
    // The flange turns only about its z axis.
    let x = Isometry3::new(
        Vector3::new(0.02, -0.05, 0.08),
        Vector3::new(0.3, -1.2, 0.5),
    );
    let w = Isometry3::new(Vector3::new(0.6, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.3));
    let st: Vec<_> = (0..6)
        .map(|k| {
            let g = Isometry3::new(
                Vector3::new(0.4 + 0.02 * k as f64, 0.1 - 0.03 * k as f64, 0.5),
                Vector3::new(0.0, 0.0, -1.0 + 0.4 * k as f64),
            );
            (g, x.inverse() * g.inverse() * w)
        })
        .collect();
    let csv = stations_csv("parallel.csv", &st);
    let out = harvester(&[
        "calibrate",
        "handeye",
        "--stations",
        csv.to_str().unwrap(),
        "--json",
    ]);
    assert!(!out.status.success());
    let j: Value = serde_json::from_slice(&out.stdout).unwrap();
    let msg = j["degenerate"].as_str().unwrap();
    assert!(msg.contains("perpendicular"), "{msg}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("parallel.csv") && err.contains("same axis"),
        "{err}"
    );
}

#[test]
fn bad_station_files_name_the_row_and_column() {
    let good = std::fs::read_to_string(fixture_csv("eye_in_hand")).unwrap();
    let lines: Vec<&str> = good.lines().collect();
    let write = |name: &str, text: String| {
        let p = tmp(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let args = |p: &PathBuf| {
        vec![
            "calibrate".to_string(),
            "handeye".into(),
            "--stations".into(),
            p.display().to_string(),
        ]
    };
    let run = |p: &PathBuf| {
        let a = args(p);
        fails(&a.iter().map(|s| s.as_str()).collect::<Vec<_>>())
    };

    let two = write("two.csv", lines[..3].join("\n"));
    let e = run(&two);
    assert!(
        e.contains("too few stations") && e.contains("2 given"),
        "{e}"
    );

    // The stations file with field `col` of line `line` replaced.
    let with_field = |line: usize, col: usize, value: &str| {
        let mut all: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        let mut f: Vec<&str> = all[line].split(',').collect();
        f[col] = value;
        all[line] = f.join(",");
        all.join("\n")
    };
    let e = run(&write("nan.csv", with_field(2, 22, "NaN"))); // t2c_tx
    assert!(
        e.contains("row 1") && e.contains("t2c_tx") && e.contains("not finite"),
        "{e}"
    );

    let e = run(&write("skew.csv", with_field(4, 1, "0.5"))); // g2b_r00
    assert!(
        e.contains("row 3") && e.contains("g2b_r00..g2b_r22") && e.contains("not a rotation"),
        "{e}"
    );

    let mut short: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
    short[5] = short[5].rsplit_once(',').unwrap().0.to_string();
    let e = run(&write("short.csv", short.join("\n")));
    assert!(
        e.contains("line 6") && e.contains("24 fields") && e.contains("25 columns"),
        "{e}"
    );

    let missing = write("missing.csv", good.replace("t2c_tz", "t2c_z"));
    let e = run(&missing);
    assert!(e.contains("missing column t2c_tz"), "{e}");

    let csv = fixture_csv("eye_in_hand");
    let e = fails(&[
        "calibrate",
        "handeye",
        "--stations",
        csv.to_str().unwrap(),
        "--method",
        "opencv",
    ]);
    assert!(
        e.contains("unknown method") && e.contains("--method"),
        "{e}"
    );
    let e = fails(&["calibrate", "handeye", "--stations", "/nonexistent/st.csv"]);
    assert!(e.contains("/nonexistent/st.csv"), "{e}");
}

/// Camera points in a 0.3 x 0.2 x 0.15 m volume at 0.4-0.55 m, and the camera -> base transform.
fn touch_rig() -> (Vec<Vector3<f64>>, Isometry3<f64>) {
    let cam: Vec<Vector3<f64>> = (0..12)
        .map(|k| {
            let k = k as f64;
            Vector3::new(
                -0.15 + 0.3 * ((k * 0.37) % 1.0),
                -0.1 + 0.2 * ((k * 0.61) % 1.0),
                0.4 + 0.15 * ((k * 0.23) % 1.0),
            )
        })
        .collect();
    let t = Isometry3::new(Vector3::new(0.3, 0.5, 0.9), Vector3::new(2.0, 0.1, -0.3));
    (cam, t)
}

fn pairs_csv(
    name: &str,
    rows: &[(Vector3<f64>, Vector3<f64>)],
    sigma: Option<Vector3<f64>>,
) -> PathBuf {
    let mut text = String::from("id,cam_x,cam_y,cam_z,base_x,base_y,base_z");
    if sigma.is_some() {
        text += ",cam_sx,cam_sy,cam_sz";
    }
    text += "\n";
    for (k, (c, b)) in rows.iter().enumerate() {
        text += &format!(
            "p{k},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e}",
            c.x, c.y, c.z, b.x, b.y, b.z
        );
        if let Some(s) = sigma {
            text += &format!(",{},{},{}", s.x, s.y, s.z);
        }
        text += "\n";
    }
    let p = tmp(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn points_recovers_the_transform_and_probe_touch_reports_the_table() {
    let (cam, t) = touch_rig();
    let exact: Vec<_> = cam
        .iter()
        .map(|c| (*c, (t * Point3::from(*c)).coords))
        .collect();
    let csv = pairs_csv("pairs.csv", &exact, None);
    let out_file = tmp("points.json");
    let j = json_ok(&[
        "calibrate",
        "points",
        "--pairs",
        csv.to_str().unwrap(),
        "--out",
        out_file.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(j["weighted"], false);
    assert_eq!(j["per_point"].as_array().unwrap().len(), 12);
    assert!(max_diff(&isometry_from_json(&j["transform"]), &t) < 1e-9);
    assert!(j["fre_rms_mm"].as_f64().unwrap() < 1e-6);
    assert!(
        j["predicted_tre_mm"]["edges"].as_f64().unwrap()
            >= j["predicted_tre_mm"]["centre"].as_f64().unwrap()
    );
    let weighted = pairs_csv("pairs_w.csv", &exact, Some(Vector3::new(3e-4, 3e-4, 3e-3)));
    let jw = json_ok(&[
        "calibrate",
        "points",
        "--pairs",
        weighted.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(jw["weighted"], true);
    assert!(max_diff(&isometry_from_json(&jw["transform"]), &t) < 1e-9);

    // Touched points off by known amounts: dX, dY, dZ are measured minus touched.
    let offsets: Vec<Vector3<f64>> = (0..12)
        .map(|k| {
            Vector3::new(
                0.001 * (k % 3) as f64,
                -0.002 * (k % 2) as f64,
                0.0005 * k as f64,
            )
        })
        .collect();
    let touched: Vec<_> = exact
        .iter()
        .zip(&offsets)
        .map(|((c, b), o)| (*c, b - o))
        .collect();
    let csv = pairs_csv("touched.csv", &touched, None);
    let plot = tmp("de.svg");
    let j = json_ok(&[
        "probe-touch",
        "report",
        "--pairs",
        csv.to_str().unwrap(),
        "--transform",
        out_file.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
        "--json",
    ]);
    let pp = j["per_point"].as_array().unwrap();
    assert_eq!(pp.len(), 12);
    for (p, o) in pp.iter().zip(&offsets) {
        assert!((p["dx_mm"].as_f64().unwrap() - o.x * 1e3).abs() < 1e-6);
        assert!((p["dy_mm"].as_f64().unwrap() - o.y * 1e3).abs() < 1e-6);
        assert!((p["dz_mm"].as_f64().unwrap() - o.z * 1e3).abs() < 1e-6);
        assert!((p["de_mm"].as_f64().unwrap() - o.norm() * 1e3).abs() < 1e-6);
    }
    let de: Vec<f64> = offsets.iter().map(|o| o.norm() * 1e3).collect();
    let mean = de.iter().sum::<f64>() / 12.0;
    let sd = (de.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 11.0).sqrt();
    let s = &j["stats_abs_mm"]["de"];
    assert!((s["mean"].as_f64().unwrap() - mean).abs() < 1e-6);
    assert!((s["std"].as_f64().unwrap() - sd).abs() < 1e-6);
    assert!((s["max"].as_f64().unwrap() - de.iter().cloned().fold(0.0, f64::max)).abs() < 1e-6);
    assert!((j["stats_abs_mm"]["dz"]["min"].as_f64().unwrap()).abs() < 1e-6);
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.starts_with("<svg") && svg.matches("<circle").count() == 12);

    let text = harvester(&[
        "probe-touch",
        "report",
        "--pairs",
        csv.to_str().unwrap(),
        "--transform",
        out_file.to_str().unwrap(),
    ]);
    assert!(text.status.success());
    assert!(String::from_utf8_lossy(&text.stdout).contains("dE"));
}

#[test]
fn probe_touch_refuses_a_camera_to_gripper_transform_and_bad_pairs() {
    let csv = fixture_csv("eye_in_hand");
    let x = tmp("cam2gripper.json");
    json_ok(&[
        "calibrate",
        "handeye",
        "--stations",
        csv.to_str().unwrap(),
        "--out",
        x.to_str().unwrap(),
        "--json",
    ]);
    let (cam, t) = touch_rig();
    let rows: Vec<_> = cam
        .iter()
        .map(|c| (*c, (t * Point3::from(*c)).coords))
        .collect();
    let pairs = pairs_csv("pp.csv", &rows, None);
    let e = fails(&[
        "probe-touch",
        "report",
        "--pairs",
        pairs.to_str().unwrap(),
        "--transform",
        x.to_str().unwrap(),
    ]);
    assert!(e.contains("field to") && e.contains("gripper"), "{e}");
    let bad = tmp("bad_pairs.csv");
    std::fs::write(
        &bad,
        "cam_x,cam_y,cam_z,base_x,base_y,base_z\n0.1,0.2,0.5,1,2,3\n0.1,abc,0.5,1,2,3\n",
    )
    .unwrap();
    let e = fails(&["calibrate", "points", "--pairs", bad.to_str().unwrap()]);
    assert!(
        e.contains("row 1") && e.contains("cam_y") && e.contains("not a number"),
        "{e}"
    );
    let few = tmp("few_pairs.csv");
    std::fs::write(
        &few,
        "cam_x,cam_y,cam_z,base_x,base_y,base_z\n0.1,0.2,0.5,1,2,3\n0.2,0.2,0.5,1,2,3\n",
    )
    .unwrap();
    let e = fails(&["calibrate", "points", "--pairs", few.to_str().unwrap()]);
    assert!(e.contains("few_pairs.csv") && e.contains("2 given"), "{e}");
}
