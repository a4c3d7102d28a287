//! The CANopen master and the emulated CiA 402 drives against an independent CANopen stack: python
//! `canopen` on `python-can`'s slcan interface (`scripts/deps.d/can.sh` installs both).
//!
//! Peer one: python's master reads our emulated drives' identity and PDO mappings by SDO, takes each
//! through the CiA 402 state machine to operation enabled and moves it in profile position mode.
//! Peer two: our master drives a python `LocalNode` with the shipped EDS through NMT, SDO upload and
//! download (expedited and segmented), PDO mapping and SYNC; the values python saw are ours. Both run
//! against `firmware_stub can-drives` as a process, whose slcan adapters on ptys are the bus (for peer
//! two, two adapters on one bus and no drives). Waits are bounds on how long to wait, never timing
//! assertions.

mod stub;

use drivers::can::slcan_port::{SlcanBus, SlcanConfig};
use drivers::canopen::NodeId;
use drivers::canopen::master::{Master, MasterConfig};
use drivers::canopen::nmt::{NmtCommand, NmtState};
use drivers::canopen::pdo::{Direction, Mapped, PdoConfig, PdoMapping};
use drivers::clock::SystemClock;
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn eds() -> PathBuf {
    repo().join("drivers/eds/harvester_cia402_drive.eds")
}

/// A running `firmware_stub can-drives`, killed on drop.
struct Drives {
    child: Child,
    _stdout: BufReader<ChildStdout>,
    links: Vec<PathBuf>,
}

impl Drives {
    fn start(adapters: usize, nodes: &str, extra: &[&str]) -> Drives {
        static N: AtomicUsize = AtomicUsize::new(0);
        let k = N.fetch_add(1, Ordering::SeqCst);
        let links: Vec<PathBuf> = (0..adapters)
            .map(|i| std::env::temp_dir().join(format!("can-peer-{}-{k}-{i}", std::process::id())))
            .collect();
        let mut cmd = Command::new(stub::built("firmware_stub"));
        cmd.args(["can-drives", "--nodes", nodes]).args(extra);
        for l in &links {
            cmd.arg("--slcan").arg(l);
        }
        let mut child = cmd
            .stdout(Stdio::piped())
            .spawn()
            .expect("start firmware_stub");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        for l in &links {
            let mut line = String::new();
            stdout.read_line(&mut line).expect("read the slcan line");
            assert!(
                line.starts_with("slcan: /dev/")
                    && line.trim_end().ends_with(&*l.to_string_lossy()),
                "stub said {line:?}"
            );
        }
        Drives {
            child,
            _stdout: stdout,
            links,
        }
    }
}

impl Drop for Drives {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        for l in &self.links {
            let _ = std::fs::remove_file(l);
        }
    }
}

fn require_python() {
    let ok = Command::new("python3")
        .args(["-c", "import can, canopen"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "python3 with python-can and canopen is needed: `bash scripts/deps.d/can.sh` installs them"
    );
}

#[test]
fn python_canopen_masters_our_emulated_drives() {
    require_python();
    let drives = Drives::start(1, "1-6", &[]);
    let out = Command::new("python3")
        .arg(repo().join("scripts/canopen_peer_drives.py"))
        .arg("--channel")
        .arg(&drives.links[0])
        .arg("--eds")
        .arg(eds())
        .args(["--nodes", "1,2,3,4,5,6", "--target", "-25000"])
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "python peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON from the peer");
    for n in 1..=6u64 {
        let r = &v["nodes"][n.to_string()];
        assert_eq!(r["device_type"], 0x0002_0192, "node {n}");
        assert_eq!(
            r["identity"],
            serde_json::json!([0xEA1, 0x402, 0x0001_0000, 0x1900_0000 + n]),
            "node {n}"
        );
        assert_eq!(r["device_name"], "harvester CiA 402 drive");
        assert_eq!(
            r["tpdo"]["1"],
            serde_json::json!([[0x6041, 0, 16], [0x6064, 0, 32]])
        );
        assert_eq!(
            r["tpdo"]["2"],
            serde_json::json!([[0x606C, 0, 32], [0x60F4, 0, 32]])
        );
        assert_eq!(
            r["rpdo"]["1"],
            serde_json::json!([[0x6040, 0, 16], [0x607A, 0, 32]])
        );
        assert_eq!(r["mode_display"], 1);
        assert_eq!(
            r["states"],
            serde_json::json!([
                "switch on disabled",
                "ready to switch on",
                "switched on",
                "operation enabled"
            ]),
            "node {n}"
        );
        assert_eq!(r["acknowledged"], true, "node {n}");
        assert_eq!(r["target_reached"], true, "node {n}");
        assert_eq!(r["final_state"], "operation enabled");
        let (target, pos) = (
            r["target"].as_i64().unwrap(),
            r["position"].as_i64().unwrap(),
        );
        assert_eq!(target, -25_000 * n as i64);
        assert!(
            (pos - target).abs() <= 1,
            "node {n}: position {pos}, target {target}"
        );
    }
}

/// The python LocalNode as a child process with its stdin and stdout.
struct LocalNode {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl LocalNode {
    fn line(&mut self) -> String {
        let mut s = String::new();
        self.stdout.read_line(&mut s).expect("read the peer");
        s
    }

    fn say(&mut self, what: &str) {
        let stdin = self.child.stdin.as_mut().expect("piped stdin");
        writeln!(stdin, "{what}").expect("write the peer");
        stdin.flush().expect("flush");
    }
}

impl Drop for LocalNode {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn our_master_drives_a_python_local_node() {
    require_python();
    let drives = Drives::start(2, "none", &[]);
    let n = NodeId::new(5).unwrap();
    let mut child = Command::new("python3")
        .arg(repo().join("scripts/canopen_peer_local_node.py"))
        .arg("--channel")
        .arg(&drives.links[1])
        .arg("--eds")
        .arg(eds())
        .args(["--node", "5"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("run python3");
    let stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
    let mut peer = LocalNode { child, stdout };
    assert_eq!(peer.line().trim(), "ready");

    let bus = SlcanBus::open(&drives.links[0], SlcanConfig::default()).expect("open slcan");
    let config = MasterConfig {
        sdo_timeout: Duration::from_secs(2),
        heartbeat_timeout_s: 1.0,
        sync_overflow: None,
    };
    let mut m = Master::new(bus, config, Arc::new(SystemClock::default()));
    m.watch_heartbeat(n);
    let deadline = Instant::now() + Duration::from_secs(20);
    while m.nmt_state(n) != Some(NmtState::PreOperational) {
        assert!(Instant::now() < deadline, "no heartbeat from the LocalNode");
        m.poll(Duration::from_millis(50)).unwrap();
    }
    m.nmt(NmtCommand::EnterPreOperational, Some(n)).unwrap();

    // Uploads: expedited and segmented, of values python set.
    assert_eq!(m.read::<i32>(n, 0x607A, 0).unwrap(), -4242);
    assert_eq!(
        m.upload(n, 0x2000, 0).unwrap(),
        b"python LocalNode, segmented upload"
    );
    assert_eq!(m.upload(n, 0x1008, 0).unwrap(), b"harvester CiA 402 drive");
    // Downloads: expedited and segmented.
    m.write(n, 0x6081, 0, 123_456u32).unwrap();
    let label = "written by the harvester master, in segments";
    m.download(n, 0x2000, 0, label.as_bytes()).unwrap();
    // An abort from python's server names the node and the object.
    let err = m.write(n, 0x1000, 0, 1u32).unwrap_err().to_string();
    assert!(err.starts_with("node 5, object 0x1000:00"), "{err}");
    assert!(err.contains("SDO abort 0x0601"), "{err}");

    // PDO mapping by SDO, then NMT start, RPDOs and SYNCs.
    let rpdo = PdoConfig {
        direction: Direction::Rx,
        number: 1,
        cob_id: PdoConfig::default_cob(Direction::Rx, 1, n),
        transmission: 1,
        mapping: PdoMapping::new(vec![Mapped::new(0x6040, 0, 16), Mapped::new(0x607A, 0, 32)])
            .unwrap(),
    };
    m.configure_pdo(n, rpdo).unwrap();
    peer.say("mapped");
    assert_eq!(peer.line().trim(), "subscribed");
    m.nmt(NmtCommand::Start, Some(n)).unwrap();
    let sent: Vec<(u16, i32)> = (1..=5).map(|k| (0x000F, -1000 * k)).collect();
    for (cw, target) in &sent {
        m.send_rpdo(n, 1, &[&cw.to_le_bytes(), &target.to_le_bytes()])
            .unwrap();
        m.sync().unwrap();
        m.process_until(Instant::now() + Duration::from_millis(20))
            .unwrap();
    }
    m.process_until(Instant::now() + Duration::from_millis(300))
        .unwrap();
    peer.say("dump");
    let v: Value = serde_json::from_str(&peer.line()).expect("JSON from the peer");
    assert!(peer.child.wait().expect("wait for the peer").success());

    assert_eq!(v["nmt_commands"], serde_json::json!([0x80, 0x01]));
    assert_eq!(v["nmt_state"], "OPERATIONAL");
    assert_eq!(v["label"], label);
    assert_eq!(v["profile_velocity"], 123_456);
    assert_eq!(v["syncs"], 5);
    assert_eq!(
        v["rpdo_config"],
        serde_json::json!({"cob_id": 0x205, "enabled": true, "trans_type": 1,
                           "map": [[0x6040, 0, 16], [0x607A, 0, 32]]})
    );
    let got: Vec<(u64, i64, i64)> = v["rpdo"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["syncs"].as_u64().unwrap(),
                r["values"][0].as_i64().unwrap(),
                r["values"][1].as_i64().unwrap(),
            )
        })
        .collect();
    // Each RPDO arrived before its SYNC: after k - 1 SYNCs.
    let want: Vec<(u64, i64, i64)> = sent
        .iter()
        .enumerate()
        .map(|(k, (cw, t))| (k as u64, i64::from(*cw), i64::from(*t)))
        .collect();
    assert_eq!(got, want);
}
