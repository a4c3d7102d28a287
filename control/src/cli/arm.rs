//! `harvester arm`: the arm controller on a serial port, by hand: status, homing, a joint move, and a
//! link benchmark.
//!
//! Everything goes through the same [`SerialArm`] driver the harvester runs, so what works here works in
//! the field. `bench` measures the link (ack round trips, state-stream rate, checksum rejections,
//! retries) with a fixed mix of queries and small moves; those figures are measured here, never
//! asserted in tests.

use anyhow::{Context, bail};
use drivers::arm::can::quantile;
use drivers::arm::link::LinkConfig;
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmError, ArmModel, Joints, MotionLimits};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ArmArgs {
    /// Serial port of the arm controller (a device, or the pty of `firmware_stub arm --pty`).
    #[arg(long, required_unless_present = "can", conflicts_with = "can")]
    pub port: Option<String>,
    /// Or: the CAN bus of six CiA 402 drives, `slcan:PATH[@BITRATE]` or `socketcan:IFNAME`
    /// (`firmware_stub can-drives` emulates them).
    #[arg(long)]
    pub can: Option<drivers::can::BusSpec>,
    /// With --can: the node ids of J1..J6.
    #[arg(long, default_value = "1-6", requires = "can")]
    pub nodes: String,
    /// With --can: the arm model file (its joints' drive scales); the shipped 700 mm arm by default.
    #[arg(long, requires = "can")]
    pub model: Option<std::path::PathBuf>,
    /// With --can: SYNCs per second.
    #[arg(long, default_value_t = 250.0, requires = "can")]
    pub rate: f64,
    #[command(subcommand)]
    pub command: ArmCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum ArmCmd {
    /// Print the controller's state.
    Status,
    /// Enable the drives and home the arm.
    Home,
    /// Move to joint positions J1..J6, degrees, and wait until settled.
    MoveJoints {
        #[arg(num_args = 6, allow_negative_numbers = true, value_name = "DEG")]
        joints: Vec<f64>,
    },
    /// Measure the link with a fixed mix of queries and small moves.
    Bench {
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
}

/// Joint moves from the command line run gently.
pub(super) const MANUAL: MotionLimits = MotionLimits {
    velocity: 0.5,
    acceleration: 1.0,
};
/// Longest a move or homing may take before the command gives up.
pub(super) const MOVE_TIMEOUT: Duration = Duration::from_secs(120);

/// The six angles of `move-joints` (degrees on the command line), in radians.
pub(super) fn joint_target(degrees: &[f64]) -> anyhow::Result<Joints> {
    degrees
        .iter()
        .map(|d| d.to_radians())
        .collect::<Vec<_>>()
        .try_into()
        .map_err(|_| anyhow::anyhow!("move-joints takes six angles"))
}

/// What a settled `move-joints` prints: the largest joint error against its target.
pub(super) fn print_settled(reached: &Joints, target: &Joints) {
    let worst = (0..6)
        .map(|j| (reached[j] - target[j]).abs().to_degrees())
        .fold(0.0, f64::max);
    println!("settled; largest joint error {worst:.4} deg");
}

/// `bench --seconds`, checked.
pub(super) fn bench_duration(seconds: f64) -> anyhow::Result<Duration> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        bail!("--seconds {seconds}: expected 0 < N <= 3600");
    }
    Ok(Duration::from_secs_f64(seconds))
}

pub fn run(args: ArmArgs) -> anyhow::Result<()> {
    let Some(port) = args.port.clone() else {
        return super::arm_can::run(args);
    };
    let connect = || {
        SerialArm::connect(&port, ArmModel::default_700mm(), LinkConfig::default())
            .with_context(|| format!("arm on {port}"))
    };
    match args.command {
        ArmCmd::Status => status(&mut connect()?),
        ArmCmd::Home => {
            let mut arm = connect()?;
            home(&mut arm)?;
            status(&mut arm)
        }
        ArmCmd::MoveJoints { joints } => {
            let target = joint_target(&joints)?;
            let mut arm = connect()?;
            if !arm.controller_state()?.homed {
                bail!("the arm is not homed: run `harvester arm --port {port} home` first");
            }
            arm.enable()?;
            arm.move_joints(&target, MANUAL)?;
            let end = arm.wait_settled(MOVE_TIMEOUT)?;
            print_settled(&end.joints, &target);
            status(&mut arm)
        }
        ArmCmd::Bench { seconds, json } => {
            let duration = bench_duration(seconds)?;
            let mut arm = connect()?;
            home(&mut arm)?;
            let r = bench(&mut arm, duration)?;
            if json {
                println!("{}", serde_json::to_string(&r.json())?);
            } else {
                print!("{}", r.table());
            }
            Ok(())
        }
    }
}

fn home(arm: &mut SerialArm) -> anyhow::Result<()> {
    arm.enable()?;
    arm.home()?;
    arm.wait_settled(MOVE_TIMEOUT)?;
    arm.wait_for(|s| s.homed, MOVE_TIMEOUT)
        .context("homing ended but the controller does not report homed")?;
    Ok(())
}

fn status(arm: &mut SerialArm) -> anyhow::Result<()> {
    let s = arm.controller_state()?;
    let q: Vec<String> = s
        .joints
        .iter()
        .map(|v| format!("{:.3}", v.to_degrees()))
        .collect();
    let p = s.tcp.translation.vector * 1e3;
    println!(
        "controller time {:.3} s, state stream {} Hz",
        s.stamp_s,
        arm.state_hz()
    );
    println!("joints (deg)    {}", q.join(" "));
    println!("tcp (mm)        {:.2} {:.2} {:.2}", p.x, p.y, p.z);
    println!(
        "motion {:?}, enabled {}, homed {}, e-stop {}, protective stop {}, fault {}, tool {:?}",
        s.motion, s.enabled, s.homed, s.estop, s.protective_stop, s.fault, s.tool
    );
    Ok(())
}

/// What `bench` measured.
struct Bench {
    rtt_ms: Vec<f64>,
    state_hz: f64,
    expected_state_hz: f64,
    errors: u64,
    commands: u64,
    crc_rejected: u64,
    retries: u64,
    timeouts: u64,
}

/// Commands of the mix between two moves.
const QUERIES_PER_MOVE: usize = 9;
/// A pause between commands, so that the mix is a steady load rather than a flood.
const PACE: Duration = Duration::from_millis(2);

fn bench(arm: &mut SerialArm, duration: Duration) -> anyhow::Result<Bench> {
    let home = arm.state()?.joints;
    let before = arm.stats();
    let start = Instant::now();
    let (mut rtt_ms, mut errors, mut commands) = (Vec::new(), 0u64, 0u64);
    let mut i = 0usize;
    while start.elapsed() < duration {
        let is_move = i.is_multiple_of(QUERIES_PER_MOVE + 1);
        if is_move {
            // Not timed: wait for the last small move to end before the next.
            if let Err(e) = arm.wait_settled(MOVE_TIMEOUT) {
                eprintln!("bench: {e}");
                errors += 1;
            }
        }
        let t = Instant::now();
        let result = if is_move {
            let mut q = home;
            q[0] += if (i / (QUERIES_PER_MOVE + 1)).is_multiple_of(2) {
                0.01
            } else {
                -0.01
            };
            arm.move_joints(&q, MANUAL)
        } else {
            arm.query().map(drop)
        };
        commands += 1;
        match result {
            Ok(()) => rtt_ms.push(t.elapsed().as_secs_f64() * 1e3),
            Err(ArmError::Timeout(_)) => {}
            Err(e) => {
                eprintln!("bench: {e}");
                errors += 1;
            }
        }
        i += 1;
        std::thread::sleep(PACE);
    }
    let elapsed = start.elapsed().as_secs_f64();
    let after = arm.stats();
    Ok(Bench {
        rtt_ms,
        state_hz: (after.state_frames - before.state_frames) as f64 / elapsed,
        expected_state_hz: f64::from(arm.state_hz()),
        errors,
        commands,
        crc_rejected: after.crc_rejected - before.crc_rejected,
        retries: after.retries - before.retries,
        timeouts: after.timeouts - before.timeouts,
    })
}

impl Bench {
    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "rtt_p50_ms": quantile(&self.rtt_ms, 0.5),
            "rtt_p99_ms": quantile(&self.rtt_ms, 0.99),
            "state_hz": self.state_hz,
            "expected_state_hz": self.expected_state_hz,
            "crc_rejected": self.crc_rejected,
            "retries": self.retries,
            "timeouts": self.timeouts,
            "errors": self.errors,
            "commands": self.commands,
        })
    }

    fn table(&self) -> String {
        format!(
            "commands         {}\n\
             ack rtt p50      {:.3} ms\n\
             ack rtt p99      {:.3} ms\n\
             state stream     {:.2} Hz (controller: {} Hz)\n\
             crc rejected     {}\n\
             retries          {}\n\
             timeouts         {}\n\
             errors           {}\n",
            self.commands,
            quantile(&self.rtt_ms, 0.5),
            quantile(&self.rtt_ms, 0.99),
            self.state_hz,
            self.expected_state_hz,
            self.crc_rejected,
            self.retries,
            self.timeouts,
            self.errors,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_use_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 51.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }
}
