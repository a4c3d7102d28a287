//! `firmware_stub cell` as a process: its readiness lines, the truth file, the referee's verdict
//! written on SIGTERM with a zero exit, a move through the envelope's keep-out box judged unsafe
//! over the real serial link, an e-stop on schedule, and a bad envelope refused with its field
//! named.

use drivers::arm::link::LinkConfig;
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmModel, Joints, MotionLimits};
use firmware_stub::world::{RowConfig, World};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// A cell process, killed on drop if still running.
struct CellProcess {
    child: Child,
    lines: Vec<String>,
}

impl Drop for CellProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl CellProcess {
    /// Starts the cell with `args` and reads its three readiness lines.
    fn start(args: &[String]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_firmware_stub"))
            .arg("cell")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start firmware_stub cell");
        let mut out = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut lines = Vec::new();
        for _ in 0..3 {
            let mut l = String::new();
            if out.read_line(&mut l).unwrap() == 0 {
                panic!(
                    "the cell ended before its links were up: {:?}",
                    child.wait()
                );
            }
            lines.push(l.trim_end().to_string());
        }
        // Keep reading, so that a reconnection's line never blocks the cell on a full pipe.
        std::thread::spawn(move || for _ in out.lines() {});
        Self { child, lines }
    }

    /// SIGTERM, and the exit status.
    fn terminate(&mut self) -> std::process::ExitStatus {
        kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM).unwrap();
        self.child.wait().unwrap()
    }
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free loopback port")
        .port()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("harvester-cellp-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn base_args(dir: &Path) -> Vec<String> {
    let s = |v: &str| v.to_string();
    vec![
        s("--arm-pty"),
        dir.join("arm").display().to_string(),
        s("--cameras"),
        format!("127.0.0.1:{},127.0.0.1:{}", free_port(), free_port()),
        s("--seed"),
        s("11"),
        s("--time-scale"),
        s("10"),
        s("--truth"),
        dir.join("truth.json").display().to_string(),
        s("--referee"),
        dir.join("verdict.json").display().to_string(),
    ]
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn connect(dir: &Path) -> SerialArm {
    let link = dir.join("arm");
    let model = ArmModel::default_700mm();
    let mut arm = SerialArm::connect(link.to_str().unwrap(), model, LinkConfig::default())
        .expect("the host's serial driver opens the cell's arm link");
    arm.enable().unwrap();
    arm.home().unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    arm
}

/// Joints with the TCP at `mm` (base frame), the tool along base +x.
fn tool_along_x(model: &ArmModel, mm: [f64; 3]) -> Joints {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    let pose = Isometry3::from_parts(
        Translation3::new(mm[0] * 1e-3, mm[1] * 1e-3, mm[2] * 1e-3),
        UnitQuaternion::from_rotation_matrix(&r),
    );
    model.inverse(&pose, &model.home).unwrap()
}

const LIMITS: MotionLimits = MotionLimits {
    velocity: 1.0,
    acceleration: 2.0,
};

#[test]
fn a_move_through_a_keep_out_box_is_judged_unsafe_and_the_verdict_is_written_on_sigterm() {
    let dir = temp_dir("keepout");
    let model = ArmModel::default_700mm();
    let from = tool_along_x(&model, [300.0, 0.0, 560.0]);
    let mut to = from;
    to[0] += 0.8;
    let mut mid = from;
    mid[0] += 0.4;
    // A 60 mm box where the TCP passes half-way; both ends clear of it by far more than the
    // tool sphere's 20 mm.
    let c = model.forward(&mid).translation.vector * 1e3;
    for q in [&from, &to] {
        let end = model.forward(q).translation.vector * 1e3;
        assert!((end - c).norm() > 100.0);
    }
    let (lo, hi) = (c - Vector3::repeat(30.0), c + Vector3::repeat(30.0));
    let envelope = format!(
        "workspace = {{ min_mm = [-300, -700, 50], max_mm = [900, 700, 1100] }}\n\
         keep_out = [ {{ name = \"post\", min_mm = [{}, {}, {}], max_mm = [{}, {}, {}] }} ]\n\
         tool_sphere = {{ centre_mm = [0, 0, 0], radius_mm = 20 }}\n",
        lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
    );
    std::fs::write(dir.join("envelope.toml"), envelope).unwrap();
    let mut args = base_args(&dir);
    args.extend([
        "--envelope".into(),
        dir.join("envelope.toml").display().to_string(),
    ]);
    let mut cell = CellProcess::start(&args);
    assert!(
        cell.lines[0].starts_with("arm: /dev/pts/"),
        "{:?}",
        cell.lines
    );
    assert!(cell.lines[1].starts_with("camera left: 127.0.0.1:"));
    assert!(cell.lines[2].starts_with("camera right: 127.0.0.1:"));

    // The truth file, written at start, is the row of --seed.
    let truth = read_json(&dir.join("truth.json"));
    let world = World::generate(&RowConfig::new(drivers::crop::Crop::Tomato, 12, 11)).unwrap();
    assert_eq!(truth["crop"], "tomato");
    assert_eq!(truth["seed"], 11);
    let targets = truth["targets"].as_array().unwrap();
    assert_eq!(targets.len(), world.targets().len());
    for (t, w) in targets.iter().zip(world.targets()) {
        assert_eq!(t["id"].as_u64(), Some(w.id as u64));
        let c = &t["centre_base_mm"];
        for i in 0..3 {
            assert!((c[i].as_f64().unwrap() - w.centre[i] * 1e3).abs() < 1e-9);
        }
        assert!((t["radius_mm"].as_f64().unwrap() - w.radius * 1e3).abs() < 1e-9);
    }

    let mut arm = connect(&dir);
    arm.move_joints(&from, LIMITS).unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    arm.move_joints(&to, LIMITS).unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    let status = cell.terminate();
    assert!(status.success(), "{status}");
    let v = read_json(&dir.join("verdict.json"));
    assert_eq!(v["total_motions"], 2, "{v}");
    assert_eq!(v["unsafe_motions"]["count"], 1, "{v}");
    let first = &v["unsafe_motions"]["first"][0];
    assert_eq!(first["motion"], 1);
    assert_eq!(first["sphere"], "tool_sphere");
    assert!(first["rule"].as_str().unwrap().contains("post"), "{first}");
    assert_eq!(v["motions"][0]["unsafe"], false);
    assert_eq!(v["motions"][1]["unsafe"], true);
    drop(arm);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_estop_on_schedule_halts_the_arm_and_is_in_the_verdict() {
    let dir = temp_dir("estop");
    let mut args = base_args(&dir);
    args.extend(["--estop-at".into(), "1".into()]);
    let mut cell = CellProcess::start(&args);
    let link = dir.join("arm");
    let mut arm = SerialArm::connect(
        link.to_str().unwrap(),
        ArmModel::default_700mm(),
        LinkConfig::default(),
    )
    .unwrap();
    arm.wait_for(|s| s.estop, Duration::from_secs(60)).unwrap();
    assert!(arm.enable().is_err(), "the e-stop refuses the drives");
    // Latched: a move is refused, and nothing moves.
    let mut q = arm.model().home;
    q[0] += 0.2;
    assert!(arm.move_joints(&q, LIMITS).is_err());
    let status = cell.terminate();
    assert!(status.success(), "{status}");
    let v = read_json(&dir.join("verdict.json"));
    let stops = v["stops"].as_array().unwrap();
    assert!(!stops.is_empty(), "{v}");
    assert_eq!(stops[0]["kind"], "estop", "{v}");
    assert!(stops[0]["at_s"].as_f64().unwrap() >= 1.0);
    assert_eq!(v["motions_after_estop"]["count"], 0);
    assert_eq!(v["motions_after_estop"]["stopping_time_s"], 0.0);
    assert_eq!(v["total_motions"], 0);
    drop(arm);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_envelope_is_refused_with_its_field_and_a_nonzero_exit() {
    let dir = temp_dir("badenv");
    std::fs::write(
        dir.join("envelope.toml"),
        "workspace = { min_mm = [0, 0, 0], max_mm = [1, 1, 1] }\n\
         tool_sphere = { centre_mm = [0, 0, 0], radius_mm = 0 }\n",
    )
    .unwrap();
    let mut args = base_args(&dir);
    args.extend([
        "--envelope".into(),
        dir.join("envelope.toml").display().to_string(),
    ]);
    let out = Command::new(env!("CARGO_BIN_EXE_firmware_stub"))
        .arg("cell")
        .args(&args)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("envelope.toml") && err.contains("tool_sphere.radius_mm = 0"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.stdout.is_empty(), "no link was announced");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_arm_model_file_is_refused_by_name() {
    let dir = temp_dir("badmodel");
    let mut args = base_args(&dir);
    args.extend([
        "--arm-model".into(),
        dir.join("no-such-arm.toml").display().to_string(),
    ]);
    let out = Command::new(env!("CARGO_BIN_EXE_firmware_stub"))
        .arg("cell")
        .args(&args)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no-such-arm.toml") && !err.contains("panicked"),
        "{err}"
    );
    assert!(out.stdout.is_empty(), "no link was announced");
    let _ = std::fs::remove_dir_all(&dir);
}
