//! The emulated ZED 2 (`firmware_stub zed2`) as a child process in a folder of its own, and the
//! environment that makes its nodes reach it (the LD_PRELOAD shim); killed and removed on drop.

#![allow(dead_code)] // each test binary uses its own part of this module

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

#[path = "../stub/mod.rs"]
mod stub;

pub struct Emulated {
    child: Child,
    pub root: PathBuf,
    pub video: PathBuf,
    pub env: Vec<(String, String)>,
}

impl Drop for Emulated {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

/// `target/<profile>/harvester`, beside the stub (scripts/test.sh builds both).
pub fn harvester() -> PathBuf {
    let bin = stub::built("firmware_stub").with_file_name("harvester");
    assert!(
        bin.exists(),
        "{} not found: build it first with `cargo build --release -p control --bin harvester`",
        bin.display()
    );
    bin
}

/// The factory calibration of the emulated unit (serial 8452341), shipped with the tests.
pub fn conf() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/calib/SN8452341.conf")
}

/// Starts the emulator with `extra` options and waits until it serves.
pub fn start(extra: &[&str]) -> Emulated {
    static N: AtomicU32 = AtomicU32::new(0);
    let root = std::env::temp_dir().join(format!(
        "harvester-zed2-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&root);
    let mut child = Command::new(stub::built("firmware_stub"))
        .arg("zed2")
        .arg("--root")
        .arg(&root)
        .arg("--conf")
        .arg(conf())
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start firmware_stub zed2");
    let out = child.stdout.take().expect("piped stdout");
    let mut video = None;
    let mut env = Vec::new();
    for line in BufReader::new(out).lines() {
        let line = line.expect("firmware_stub zed2 output");
        if let Some(v) = line.strip_prefix("video: ") {
            video = Some(PathBuf::from(v));
        } else if let Some(kv) = line.strip_prefix("env: ") {
            let (k, v) = kv.split_once('=').expect("env: KEY=VALUE");
            env.push((k.to_string(), v.to_string()));
        } else if line.starts_with("serial: ") {
            break;
        }
    }
    Emulated {
        child,
        root,
        video: video.expect("firmware_stub zed2 printed its video node"),
        env,
    }
}

impl Emulated {
    /// `program` with the emulator's environment.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    /// The emulated sysfs root (what the driver's discovery is pointed at).
    pub fn sysfs(&self) -> PathBuf {
        self.root.join("sys")
    }

    /// The emulated nodes' folder.
    pub fn dev(&self) -> PathBuf {
        self.root.join("dev")
    }

    /// Kills the emulator: the camera unplugged.
    pub fn unplug(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs a Debian tool, which must be installed (scripts/deps.d/zed2.sh), and returns its stdout
/// and stderr together and whether it succeeded.
pub fn run_tool(mut c: Command, package: &str) -> (bool, String) {
    let program = c.get_program().to_string_lossy().into_owned();
    let out = c.output().unwrap_or_else(|e| {
        panic!("cannot run {program} ({e}): install {package} (bash scripts/deps.d/zed2.sh)")
    });
    let mut text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.push_str(&String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}
