//! Hardware-in-the-loop tests of the arm's serial link: the real driver ([`SerialArm`]) against the
//! emulated controller firmware running as its own process, `firmware_stub arm --pty`, over a
//! pseudo-terminal, exactly as it would talk to a controller on a USB serial adapter.
//!
//! The stub binary is looked up beside this test's executable (`target/<profile>/firmware_stub`);
//! `cargo build -p firmware_stub` (with the same profile) builds it, and `scripts/test.sh` does so
//! before testing. Waits below are bounds on how long to wait for an event, never assertions about
//! timing: latency is measured by `harvester arm bench`, not asserted here.

mod stub;

use drivers::arm::link::{HEARTBEAT_PERIOD, Heartbeat, Link, LinkConfig};
use drivers::arm::protocol::{CtrlMsg, HostMsg, ToolCommand, WireState};
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmError, ArmModel, MotionLimits, MotionStatus, RejectCode};
use drivers::effector::ToolAction;
use nalgebra::Isometry3;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const LIMITS: MotionLimits = MotionLimits {
    velocity: 1.0,
    acceleration: 2.0,
};
/// Generous bound for anything the stub should do within a second or two.
const WAIT: Duration = Duration::from_secs(20);

/// A running `firmware_stub arm --pty --link LINK`, killed on drop.
struct Stub {
    child: Child,
    /// Held open: the stub prints again on reconnection and must not meet a closed pipe.
    _stdout: BufReader<ChildStdout>,
    link: PathBuf,
}

impl Stub {
    fn start(extra: &[&str]) -> Stub {
        static N: AtomicUsize = AtomicUsize::new(0);
        let link = std::env::temp_dir().join(format!(
            "arm-hil-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        ));
        let mut child = Command::new(stub::built("firmware_stub"))
            .args(["arm", "--pty", "--link"])
            .arg(&link)
            .args(extra)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start firmware_stub");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read the pty line");
        assert!(line.starts_with("pty: /dev/"), "stub said {line:?}");
        Stub {
            child,
            _stdout: stdout,
            link,
        }
    }

    fn path(&self) -> &str {
        self.link.to_str().expect("utf-8 temp path")
    }

    fn connect(&self, config: LinkConfig) -> SerialArm {
        SerialArm::connect(self.path(), ArmModel::default_700mm(), config).expect("handshake")
    }

    /// Connected, enabled and homed.
    fn ready_arm(&self) -> SerialArm {
        let mut arm = self.connect(LinkConfig::default());
        arm.enable().unwrap();
        arm.home().unwrap();
        arm.wait_settled(WAIT).unwrap();
        arm.wait_for(|s| s.homed, WAIT).unwrap();
        arm
    }
}

impl Drop for Stub {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.link);
    }
}

fn code(e: ArmError) -> RejectCode {
    match e {
        ArmError::Rejected { code, .. } => code,
        other => panic!("expected a rejection, got {other}"),
    }
}

fn deg(rad: f64) -> f64 {
    rad.to_degrees()
}

#[test]
fn handshake_reports_version_rate_and_a_fresh_controller() {
    let stub = Stub::start(&[]);
    let mut arm = stub.connect(LinkConfig::default());
    assert_eq!(arm.state_hz(), 125);
    let s = arm.controller_state().unwrap();
    assert!(!s.homed && !s.enabled);
    assert_eq!(arm.state().unwrap().motion, MotionStatus::Idle);
}

#[test]
fn motion_is_refused_before_homing() {
    let stub = Stub::start(&[]);
    let mut arm = stub.connect(LinkConfig::default());
    let before = arm.state().unwrap().joints;
    let mut q = before;
    q[0] += 0.2;
    assert_eq!(
        code(arm.move_joints(&q, LIMITS).unwrap_err()),
        RejectCode::ProtectiveStop,
        "drives are disabled at boot"
    );
    arm.enable().unwrap();
    assert_eq!(
        code(arm.move_joints(&q, LIMITS).unwrap_err()),
        RejectCode::NotHomed
    );
    assert_eq!(arm.query().unwrap().joints, before);
}

#[test]
fn a_joint_move_settles_within_a_hundredth_of_a_degree() {
    let stub = Stub::start(&["--time-scale", "4"]);
    let mut arm = stub.ready_arm();
    let mut target = arm.state().unwrap().joints;
    target[0] += 0.4;
    target[1] -= 0.15;
    target[3] += 0.3;
    arm.move_joints(&target, LIMITS).unwrap();
    let end = arm.wait_settled(WAIT).unwrap();
    assert_eq!(end.motion, MotionStatus::Settled);
    for (j, (got, want)) in end.joints.iter().zip(&target).enumerate() {
        let err = deg((got - want).abs());
        assert!(err < 0.01, "J{} off by {err} deg", j + 1);
    }
}

#[test]
fn a_cartesian_move_reaches_its_pose_within_a_tenth_of_a_millimetre() {
    let stub = Stub::start(&["--time-scale", "4"]);
    let mut arm = stub.ready_arm();
    let start = arm.state().unwrap().tcp;
    let target = Isometry3::translation(0.03, -0.08, -0.10) * start;
    arm.move_linear(
        &target,
        MotionLimits {
            velocity: 0.3,
            acceleration: 1.0,
        },
    )
    .unwrap();
    let end = arm.wait_settled(WAIT).unwrap();
    let err_mm = (end.tcp.translation.vector - target.translation.vector).norm() * 1e3;
    assert!(err_mm < 0.1, "TCP off by {err_mm} mm");
}

#[test]
fn out_of_limit_and_out_of_workspace_targets_are_nacked_and_nothing_moves() {
    let stub = Stub::start(&[]);
    let mut arm = stub.ready_arm();
    let before = arm.query().unwrap();
    let mut q = before.joints;
    q[2] = 2.0;
    // The driver refuses without sending...
    assert_eq!(
        code(arm.move_joints(&q, LIMITS).unwrap_err()),
        RejectCode::OutsideJointLimits
    );
    // Straight down through the floor of the workspace (z >= 50 mm), within reach.
    let mut far = arm.state().unwrap().tcp;
    far.translation.z = 0.02;
    assert_eq!(
        code(arm.move_linear(&far, LIMITS).unwrap_err()),
        RejectCode::OutsideWorkspace
    );
    assert_eq!(
        arm.query().unwrap().handled,
        before.handled + 1,
        "only the query arrived"
    );
    drop(arm);
    // ...and the controller itself nacks the same targets sent raw.
    let mut raw = Link::open(stub.path(), LinkConfig::default()).unwrap();
    let nack = |c: RejectCode| CtrlMsg::Nack { code: c as u16 };
    let sent = raw.request(&HostMsg::MoveJoints {
        target: q,
        limits: LIMITS,
    });
    assert_eq!(sent.unwrap().1, nack(RejectCode::OutsideJointLimits));
    let sent = raw.request(&HostMsg::MoveLinear {
        target: far,
        limits: LIMITS,
    });
    assert_eq!(sent.unwrap().1, nack(RejectCode::OutsideWorkspace));
    let CtrlMsg::State(after) = raw.request(&HostMsg::Query).unwrap().1 else {
        panic!("query answered without a state");
    };
    assert_eq!(after.joints, before.joints);
    assert_eq!(after.motion_seq, before.motion_seq, "no move was started");
    assert!(after.joint_velocities.iter().all(|v| *v == 0.0));
}

#[test]
fn the_watchdog_trips_on_silence_and_latches_until_reset() {
    let stub = Stub::start(&[]);
    let silent = LinkConfig {
        heartbeat: Heartbeat::Silent,
        ..LinkConfig::default()
    };
    let mut arm = stub.connect(silent);
    arm.enable().unwrap();
    arm.home().unwrap();
    // Reading the stream sends nothing: the host is silent now.
    let s = arm.wait_for(|s| s.protective_stop, WAIT).unwrap();
    assert!(s.homed);
    let mut q = s.joints;
    q[0] += 0.1;
    assert_eq!(
        code(arm.move_joints(&q, LIMITS).unwrap_err()),
        RejectCode::ProtectiveStop
    );
    arm.reset().unwrap();
    assert!(!arm.query().unwrap().protective_stop);
}

#[test]
fn a_caller_driven_heartbeat_keeps_the_arm_up_only_while_its_caller_is_alive() {
    let stub = Stub::start(&[]);
    let mut arm = stub.connect(LinkConfig {
        heartbeat: Heartbeat::Caller(HEARTBEAT_PERIOD),
        ..LinkConfig::default()
    });
    arm.enable().unwrap();
    arm.home().unwrap();
    // A caller waiting inside the link is beating: five watchdog periods pass without a trip.
    let waited = arm.wait_for(|s| s.protective_stop, Duration::from_secs(1));
    assert!(
        matches!(waited, Err(ArmError::Timeout(_))),
        "tripped while the caller waited in the link: {waited:?}"
    );
    // A loop beating every period keeps it up too.
    for _ in 0..10 {
        arm.heartbeat().unwrap();
        std::thread::sleep(HEARTBEAT_PERIOD);
    }
    assert!(!arm.query().unwrap().protective_stop);
    // The caller stops anywhere but in the link: nothing beats, and the watchdog halts the arm.
    std::thread::sleep(Duration::from_millis(600));
    assert!(arm.query().unwrap().protective_stop, "no watchdog trip");
}

#[test]
fn e_stop_latches_and_motion_is_refused_until_reset() {
    let stub = Stub::start(&["--estop-at", "0.5"]);
    let mut arm = stub.connect(LinkConfig::default());
    arm.enable().unwrap();
    arm.wait_for(|s| s.estop, WAIT).unwrap();
    assert_eq!(code(arm.home().unwrap_err()), RejectCode::EStopLatched);
    assert_eq!(code(arm.enable().unwrap_err()), RejectCode::EStopLatched);
    assert_eq!(
        code(
            arm.tool(ToolCommand::Action(ToolAction::Grasp))
                .unwrap_err()
        ),
        RejectCode::EStopLatched
    );
    // Still latched a while later: nothing clears it but a reset.
    arm.wait_for(|s| s.stamp_s > 1.0, WAIT).unwrap();
    assert!(arm.query().unwrap().estop);
    arm.reset().unwrap();
    arm.home().unwrap();
    arm.wait_settled(WAIT).unwrap();
}

/// One command of the mix; each must be answered (an ack; a timeout or a nack fails the test).
fn mix_step(arm: &mut SerialArm, i: usize, home: &[f64; 6]) {
    let mut q = *home;
    q[0] += if i.is_multiple_of(2) { 0.05 } else { -0.05 };
    q[5] += 0.02 * (i % 5) as f64;
    match i % 4 {
        0 | 2 => {
            arm.move_joints(&q, LIMITS).unwrap();
            arm.wait_settled(WAIT).unwrap();
        }
        1 => {
            arm.query().unwrap();
        }
        _ => {
            let s = arm.controller_state().unwrap();
            if !matches!(s.tool, drivers::arm::protocol::ToolState::Busy(_)) {
                arm.tool(ToolCommand::Action(ToolAction::Grasp)).unwrap();
            }
        }
    }
}

#[test]
fn a_minute_of_commands_over_a_lossy_line_loses_none_and_applies_none_twice() {
    let stub = Stub::start(&[
        "--corrupt",
        "0.01",
        "--drop",
        "0.01",
        "--seed",
        "3",
        "--time-scale",
        "10",
    ]);
    let mut arm = stub.ready_arm();
    let home = arm.state().unwrap().joints;
    let start = Instant::now();
    let mut i = 0;
    while start.elapsed() < Duration::from_secs(60) {
        mix_step(&mut arm, i, &home);
        i += 1;
    }
    let s: WireState = arm.query().unwrap();
    let stats = arm.stats();
    // Every command but the handshake is counted once by the controller, retransmissions not.
    assert_eq!(u64::from(s.handled), stats.commands - 1, "{stats:?}");
    assert_eq!(stats.timeouts, 0, "{stats:?}");
    assert!(stats.retries > 0, "the line was lossy: {stats:?}");
    assert!(stats.crc_rejected > 0, "{stats:?}");
    assert!(i > 100, "only {i} commands in a minute");
}

#[test]
fn a_pulled_cable_is_reported_and_the_driver_recovers_when_the_stub_returns() {
    let stub = Stub::start(&["--disconnect-at", "1.0:1.5"]);
    let mut arm = stub.ready_arm();
    let deadline = Instant::now() + WAIT;
    let err = loop {
        match arm.state() {
            Ok(_) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => break e,
        }
        assert!(Instant::now() < deadline, "no disconnect seen");
    };
    assert!(matches!(err, ArmError::Disconnected(_)), "{err}");
    let s = loop {
        match arm.state() {
            Ok(s) => break s,
            Err(ArmError::Disconnected(_)) => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => panic!("{e}"),
        }
        assert!(Instant::now() < deadline, "never reconnected");
    };
    assert_eq!(arm.stats().reconnects, 1);
    // The silence tripped the watchdog; after an explicit reset the arm moves again.
    assert!(s.protective_stop);
    arm.reset().unwrap();
    let mut q = s.joints;
    q[0] += 0.1;
    arm.move_joints(&q, LIMITS).unwrap();
    arm.wait_settled(WAIT).unwrap();
}
