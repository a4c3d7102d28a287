//! The arm of six CiA 402 drives (`drivers::arm::can::CanArm`) against `firmware_stub can-drives` as a
//! process, over slcan on a pty: bring-up, enabling through the controlword, homing and a joint move
//! streamed in cyclic synchronous position, host-side refusals, and a drive that falls silent mid-move
//! ending in quick stop on every drive with the node named, and a master that goes away faulting every
//! drive by their heartbeat consumers. Waits are bounds, never timing assertions.

mod stub;

use drivers::arm::can::{CanArm, CanArmConfig, HEARTBEAT_LOST};
use drivers::arm::{Arm, ArmError, ArmModel, MotionLimits, MotionStatus, RejectCode};
use drivers::can::slcan_port::{SlcanBus, SlcanConfig};
use drivers::canopen::NodeId;
use drivers::canopen::master::{Master, MasterConfig};
use drivers::clock::SystemClock;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(30);
const LIMITS: MotionLimits = MotionLimits {
    velocity: 1.0,
    acceleration: 2.0,
};

struct Drives {
    child: Child,
    _stdout: BufReader<ChildStdout>,
    link: PathBuf,
}

impl Drives {
    fn start(extra: &[&str]) -> Drives {
        static N: AtomicUsize = AtomicUsize::new(0);
        let link = std::env::temp_dir().join(format!(
            "can-arm-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        ));
        let mut child = Command::new(stub::built("firmware_stub"))
            .args(["can-drives", "--nodes", "1-6", "--slcan"])
            .arg(&link)
            .args(extra)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start firmware_stub");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read the slcan line");
        assert!(line.starts_with("slcan: /dev/"), "stub said {line:?}");
        Drives {
            child,
            _stdout: stdout,
            link,
        }
    }

    fn arm(&self) -> CanArm {
        let bus = SlcanBus::open(&self.link, SlcanConfig::default()).expect("open slcan");
        let nodes = [1, 2, 3, 4, 5, 6].map(|n| NodeId::new(n).unwrap());
        let mut config = CanArmConfig::new(nodes);
        // A machine shared with builds stalls processes for tens of milliseconds: a heartbeat
        // period well above that keeps the consumer from calling a busy drive silent.
        config.heartbeat_ms = 250;
        CanArm::connect(bus, ArmModel::default_700mm(), config).expect("bring-up")
    }
}

impl Drop for Drives {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.link);
    }
}

#[test]
fn enable_home_and_move_in_cyclic_synchronous_position() {
    let drives = Drives::start(&[]);
    let mut arm = drives.arm();
    let refused = arm.move_joints(&[0.1; 6], LIMITS).unwrap_err();
    assert!(
        matches!(
            refused,
            ArmError::Rejected {
                code: RejectCode::Fault,
                ..
            }
        ),
        "{refused}"
    );
    arm.enable().unwrap();
    arm.wait(|s| s.enabled, WAIT).expect("operation enabled");
    arm.home().unwrap();
    let home = arm.wait_settled(WAIT).expect("homing settles");
    let model = ArmModel::default_700mm();
    for j in 0..6 {
        assert!(
            (home.joints[j] - model.home[j]).abs() < 1e-3,
            "J{} {}",
            j + 1,
            home.joints[j]
        );
    }
    let target = [0.3, -0.2, 0.25, 0.1, 0.6, -0.4];
    arm.move_joints(&target, LIMITS).unwrap();
    assert_eq!(arm.state().unwrap().motion, MotionStatus::Moving);
    let end = arm.wait_settled(WAIT).expect("the move settles");
    for (j, want) in target.iter().enumerate() {
        // Within two drive counts and a half: 5e-4 rad at the wrist's 5 000 counts/rad.
        assert!(
            (end.joints[j] - want).abs() < 5e-4,
            "J{} {} vs {want}",
            j + 1,
            end.joints[j],
        );
    }
    // Host-side validation: nothing is sent for a target outside the limits.
    let err = arm
        .move_joints(&[0.0, 3.0, 0.0, 0.0, 0.0, 0.0], LIMITS)
        .unwrap_err();
    assert!(
        matches!(
            err,
            ArmError::Rejected {
                code: RejectCode::OutsideJointLimits,
                ..
            }
        ),
        "{err}"
    );
    // Missed updates depend on the machine's load: `harvester arm --can bench` measures them.
    assert!(arm.stats().master.syncs > 100);
}

#[test]
fn a_silent_drive_mid_move_quick_stops_every_drive_and_is_named() {
    let drives = Drives::start(&["--silent-node", "3@6"]);
    // Still moving when node 3 falls silent.
    let mut arm = moving(&drives);
    let err = arm.wait_settled(Duration::from_secs(60)).unwrap_err();
    assert!(
        matches!(
            err,
            ArmError::Rejected {
                code: RejectCode::ProtectiveStop,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("node 3: heartbeat lost"), "{err}");
    let s = arm.state().unwrap();
    assert!(s.protective_stop);
    assert_eq!(s.fault, Some(HEARTBEAT_LOST));
    // Every drive that still talks left operation enabled (quick stop, then switch on disabled).
    let after = arm.wait(|s| !s.enabled, WAIT).unwrap();
    assert!(!after.enabled);
    let refused = arm.move_joints(&[0.0; 6], LIMITS).unwrap_err();
    assert!(
        matches!(
            refused,
            ArmError::Rejected {
                code: RejectCode::ProtectiveStop,
                ..
            }
        ),
        "{refused}"
    );
}

/// Enabled and homed, then a long slow move of J1 that is still running when a fault comes.
fn moving(drives: &Drives) -> CanArm {
    let mut arm = drives.arm();
    arm.enable().unwrap();
    arm.wait(|s| s.enabled, WAIT).expect("operation enabled");
    let slow = MotionLimits {
        velocity: 0.05,
        acceleration: 0.5,
    };
    arm.move_joints(&[1.5, 0.0, 0.0, 0.0, 0.0, 0.0], slow)
        .unwrap();
    arm
}

#[test]
fn a_drive_fault_on_demand_stops_every_drive_naming_the_node_and_its_emergency() {
    let drives = Drives::start(&["--fault-at", "5:4:0x2310"]);
    let mut arm = moving(&drives);
    let err = arm.wait_settled(Duration::from_secs(60)).unwrap_err();
    assert!(
        err.to_string()
            .contains("node 4: EMCY 0x2310 (continuous over-current)"),
        "{err}"
    );
    let s = arm.state().unwrap();
    assert!(s.protective_stop);
    assert_eq!(s.fault, Some(0x2310));
    assert!(!arm.wait(|s| !s.enabled, WAIT).unwrap().enabled);
}

#[test]
fn a_bus_off_controller_stops_the_arm_naming_the_bus() {
    let drives = Drives::start(&["--bus-off-at", "5"]);
    let mut arm = moving(&drives);
    let err = arm.wait_settled(Duration::from_secs(60)).unwrap_err();
    assert!(
        err.to_string().contains("bus-off, no drive reachable"),
        "{err}"
    );
    let s = arm.state().unwrap();
    assert!(s.protective_stop);
    assert_eq!(s.fault, Some(drivers::arm::can::BUS_OFF));
}

#[test]
fn an_adapter_that_garbles_its_lines_is_refused_naming_the_node_and_object() {
    // One line in twenty garbled: bring-up's SDO exchanges meet it at once.
    let drives = Drives::start(&["--corrupt", "0.05", "--seed", "3"]);
    let bus = SlcanBus::open(&drives.link, SlcanConfig::default());
    let err = match bus {
        Err(e) => e.to_string(),
        Ok(bus) => {
            let nodes = [1, 2, 3, 4, 5, 6].map(|n| NodeId::new(n).unwrap());
            match CanArm::connect(bus, ArmModel::default_700mm(), CanArmConfig::new(nodes)) {
                Ok(_) => panic!("bring-up passed over a garbled line"),
                Err(e) => e.to_string(),
            }
        }
    };
    assert!(
        err.contains("garbage") || (err.contains("node ") && err.contains("object 0x")),
        "{err}"
    );
}

#[test]
fn a_master_that_goes_away_faults_every_drive_by_its_heartbeat_consumer() {
    let drives = Drives::start(&[]);
    let mut arm = drives.arm();
    arm.enable().unwrap();
    arm.wait(|s| s.enabled, WAIT).expect("operation enabled");
    // The cycle, and with it the master's heartbeat, ends; nothing tells the drives to stop.
    drop(arm);
    let bus = SlcanBus::open(&drives.link, SlcanConfig::default()).expect("reopen slcan");
    let mut m = Master::new(
        bus,
        MasterConfig::default(),
        Arc::new(SystemClock::default()),
    );
    let deadline = Instant::now() + WAIT;
    for n in 1..=6 {
        let node = NodeId::new(n).unwrap();
        loop {
            // Error code (0x603F): the drive's heartbeat consumer timed out (CiA 301 0x8130).
            let code: u16 = m.read(node, 0x603F, 0).expect("error code");
            let state = drivers::canopen::drive::state(&mut m, node)
                .expect("statusword")
                .1;
            if code == 0x8130 {
                assert_eq!(state, drivers::canopen::cia402::State::Fault, "node {n}");
                break;
            }
            assert!(
                Instant::now() < deadline,
                "node {n}: error code {code:#06x}, {state:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}
