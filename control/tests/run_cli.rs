//! `harvester run` refuses a bad configuration before anything moves: one line naming the field or
//! the file, exit 1. No cell runs here, so nothing could move; what is checked is that the refusal
//! comes first and says where the fault is.

mod common;

use common::{fails_with, harvester};
use std::path::{Path, PathBuf};

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples")
}

/// The shipped cell configuration with `edit` applied, written into a folder of its own beside a copy
/// of the files it names (so its relative paths hold).
fn config(name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-run-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for f in ["cell_camera.toml", "cell_hand_eye.json"] {
        std::fs::copy(examples().join(f), dir.join(f)).unwrap();
    }
    let text = std::fs::read_to_string(examples().join("cell.toml")).unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../drivers/models/arm_700mm.toml");
    let onnx = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/virtual_row.onnx");
    let text = text
        .replace(
            "\"../../drivers/models/arm_700mm.toml\"",
            &format!("{:?}", model.display().to_string()),
        )
        .replace(
            "\"../../models/virtual_row.onnx\"",
            &format!("{:?}", onnx.display().to_string()),
        )
        .replace(
            "/tmp/harvester-cell-arm",
            &dir.join("no-arm").display().to_string(),
        );
    let file = dir.join("cell.toml");
    std::fs::write(&file, edit(text)).unwrap();
    file
}

fn run(cfg: &Path) -> std::process::Output {
    harvester(&["run", "--config", cfg.to_str().unwrap()])
}

fn one_line(out: &std::process::Output) {
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
}

#[test]
fn a_missing_hardware_field_is_named() {
    let cfg = config("no-tool", |t| {
        t.replace("tool = { kind = \"serial\" }\n", "")
    });
    let out = run(&cfg);
    fails_with(&out, &["cell.toml", "tool"]);
    one_line(&out);
    let cfg = config("no-hardware", |t| {
        let a = t.find("[hardware]").unwrap();
        let b = t.find("hand_eye = \"cell_hand_eye.json\"\n").unwrap();
        format!(
            "{}{}",
            &t[..a],
            &t[b + "hand_eye = \"cell_hand_eye.json\"\n".len()..]
        )
    });
    let out = run(&cfg);
    fails_with(&out, &["cell.toml", "field `hardware`", "missing"]);
    one_line(&out);
}

#[test]
fn a_port_that_does_not_exist_is_named() {
    let cfg = config("port", |t| t);
    let out = run(&cfg);
    fails_with(
        &out,
        &["cell.toml", "hardware.arm.port", "no-arm", "no such device"],
    );
    one_line(&out);
}

#[test]
fn an_arm_model_with_a_joint_limit_out_of_order_is_named_with_its_file() {
    let dir = std::env::temp_dir().join(format!("harvester-run-cli-{}-model", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../drivers/models/arm_700mm.toml"),
    )
    .unwrap();
    // The first joint's limits swapped.
    let bad = model.replacen(
        "min_deg = -170.0\nmax_deg = 170.0",
        "min_deg = 170.0\nmax_deg = -170.0",
        1,
    );
    assert_ne!(bad, model, "the edit applies");
    let file = dir.join("bad_arm.toml");
    std::fs::write(&file, bad).unwrap();
    let path = file.display().to_string();
    let cfg = config("model", |t| {
        let a = t.find("model = \"/").unwrap();
        let b = a + t[a..].find(".toml\"").unwrap() + ".toml\"".len();
        format!("{}model = {path:?}{}", &t[..a], &t[b..])
    });
    let out = run(&cfg);
    fails_with(&out, &["bad_arm.toml", "joints[0]", "170"]);
    one_line(&out);
}

#[test]
fn an_unreachable_scan_pose_is_named() {
    let cfg = config("scan", |t| {
        t.replace(
            "scan_tcp_mm = [300.0, 0.0, 560.0]",
            "scan_tcp_mm = [1500.0, 0.0, 560.0]",
        )
    });
    let out = run(&cfg);
    fails_with(&out, &["cell.toml", "sequence.scan_tcp_mm", "1500"]);
    one_line(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        err.matches("sequence.scan_tcp_mm").count(),
        1,
        "said once: {err}"
    );
}

#[test]
fn a_hand_eye_file_far_from_the_bracket_is_refused_naming_it() {
    let cfg = config("hand-eye", |t| t);
    let he = cfg.parent().unwrap().join("cell_hand_eye.json");
    let text = std::fs::read_to_string(&he).unwrap();
    // 60 mm off in y: beyond the 10 mm bound of [safety] hand_eye.
    std::fs::write(&he, text.replacen("0.1,", "0.16,", 1)).unwrap();
    let out = run(&cfg);
    fails_with(&out, &["cell_hand_eye.json"]);
    one_line(&out);
}

/// The cell's arm replaced by six CAN drives, with `bus`, `nodes` and `tool` as given.
fn can_arm(name: &str, bus: &str, nodes: &str, tool: &str) -> PathBuf {
    let (bus, nodes, tool) = (bus.to_string(), nodes.to_string(), tool.to_string());
    config(name, move |t| {
        let a = t.find("arm = { kind = \"serial\"").unwrap();
        let b = a + t[a..].find('\n').unwrap();
        let model = t[a..b]
            .split("model = ")
            .nth(1)
            .unwrap()
            .trim_end_matches(" }");
        let arm =
            format!("arm = {{ kind = \"can\", bus = {bus:?}, nodes = {nodes}, model = {model} }}");
        format!("{}{arm}{}", &t[..a], &t[b..]).replace(
            "tool = { kind = \"serial\" }",
            &format!("tool = {{ kind = {tool:?} }}"),
        )
    })
}

#[test]
fn a_can_arm_with_a_bad_bus_node_or_tool_is_named() {
    let cases = [
        (
            can_arm(
                "can-bus",
                "slcan:/dev/null@999",
                "[1, 2, 3, 4, 5, 6]",
                "none",
            ),
            vec!["hardware.arm.bus", "slcan:/dev/null@999", "no bit rate 999"],
        ),
        (
            can_arm("can-kind", "canbus0", "[1, 2, 3, 4, 5, 6]", "none"),
            vec!["hardware.arm.bus", "canbus0", "slcan:PATH"],
        ),
        (
            can_arm(
                "can-range",
                "socketcan:can0",
                "[1, 2, 3, 4, 5, 300]",
                "none",
            ),
            vec!["hardware.arm.nodes", "300"],
        ),
        (
            can_arm("can-five", "socketcan:can0", "[1, 2, 3, 4, 5]", "none"),
            vec!["hardware.arm.nodes", "5 node ids: an arm has 6 drives"],
        ),
        (
            can_arm("can-twice", "socketcan:can0", "[1, 2, 3, 4, 5, 5]", "none"),
            vec!["hardware.arm.nodes", "node 5 appears twice"],
        ),
        (
            can_arm("can-tool", "socketcan:can0", "[1, 2, 3, 4, 5, 6]", "serial"),
            vec!["hardware.tool.kind", "serial", "kind = \"none\""],
        ),
    ];
    for (cfg, needles) in cases {
        let out = run(&cfg);
        let mut all = vec!["cell.toml"];
        all.extend(needles);
        fails_with(&out, &all);
        one_line(&out);
    }
}

/// The shipped cell's camera line replaced by `camera`.
fn with_camera(t: String, camera: &str) -> String {
    let a = t.find("camera = { kind = \"gige-stereo\"").unwrap();
    let b = a + t[a..].find('\n').unwrap();
    format!("{}{camera}{}", &t[..a], &t[b..])
}

#[test]
fn a_zed2_camera_with_a_bad_mode_both_names_or_a_serial_not_found_is_named() {
    for (name, camera, want) in [
        (
            "zed-mode",
            r#"camera = { kind = "zed2", serial = 8452341, mode = "hd720@45" }"#,
            &["cell.toml", "hardware.camera.mode", "hd720@45", "no 45 fps"][..],
        ),
        (
            "zed-both",
            r#"camera = { kind = "zed2", serial = 8452341, device = "/dev/video0" }"#,
            &["cell.toml", "hardware.camera.serial", "8452341", "not both"],
        ),
    ] {
        let cfg = config(name, |t| with_camera(t, camera));
        let out = run(&cfg);
        fails_with(&out, want);
        one_line(&out);
    }
    // A serial no camera has: an empty sysfs tree, and an arm port that exists, so that the
    // camera is the first thing refused.
    let empty = std::env::temp_dir().join(format!("harvester-run-cli-{}-sys", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let camera = format!(
        "camera = {{ kind = \"zed2\", serial = 1267, sysfs = {:?} }}",
        empty.display().to_string()
    );
    let cfg = config("zed-serial", |t| {
        let t = with_camera(t, &camera);
        let a = t.find("port = \"").unwrap() + "port = \"".len();
        let b = a + t[a..].find('"').unwrap();
        format!("{}/dev/null{}", &t[..a], &t[b..])
    });
    let out = run(&cfg);
    fails_with(
        &out,
        &[
            "cell.toml",
            "hardware.camera.serial",
            "1267",
            "no ZED 2 / 2i with serial 1267",
        ],
    );
    one_line(&out);
}
