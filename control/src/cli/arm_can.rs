//! `harvester arm --can BUS`: the arm of six CiA 402 drives on a CAN bus, by hand: status, homing, a
//! joint move, and the control cycle's benchmark (SYNC period jitter, bus load, missed updates),
//! through the same [`CanArm`] the harvester would run. The figures are measured here, never asserted
//! in tests.

use super::arm::{
    ArmArgs, ArmCmd, MANUAL, MOVE_TIMEOUT, bench_duration, joint_target, print_settled,
};
use anyhow::{Context, bail};
use drivers::arm::can::{CanArm, CanArmConfig};
use drivers::arm::{Arm, ArmModel, MotionStatus};
use drivers::canopen::parse_nodes;
use std::time::{Duration, Instant};

pub fn run(args: ArmArgs) -> anyhow::Result<()> {
    let spec = args.can.clone().context("give --port or --can")?;
    let nodes =
        parse_nodes(&args.nodes).map_err(|e| anyhow::anyhow!("--nodes {}: {e}", args.nodes))?;
    let nodes: [_; 6] = nodes.try_into().map_err(|v: Vec<_>| {
        anyhow::anyhow!("--nodes {}: {} nodes, an arm has 6", args.nodes, v.len())
    })?;
    let model = match &args.model {
        Some(path) => ArmModel::load(path)?,
        None => ArmModel::default_700mm(),
    };
    let bus = spec.open()?;
    let mut config = CanArmConfig::new(nodes);
    config.rate_hz = args.rate;
    let mut arm = CanArm::connect(bus, model, config).context("arm over CAN")?;
    match args.command {
        ArmCmd::Status => {
            // One cycle's TPDOs make the state.
            arm.wait(|s| s.stamp_s > 0.0, Duration::from_secs(2))?;
            status(&mut arm)
        }
        ArmCmd::Home => {
            home(&mut arm)?;
            status(&mut arm)
        }
        ArmCmd::MoveJoints { joints } => {
            let target = joint_target(&joints)?;
            enable(&mut arm)?;
            arm.move_joints(&target, MANUAL)?;
            let end = arm.wait_settled(MOVE_TIMEOUT)?;
            print_settled(&end.joints, &target);
            status(&mut arm)
        }
        ArmCmd::Bench { seconds, json } => {
            let duration = bench_duration(seconds)?;
            home(&mut arm)?;
            let before = arm.stats();
            let moves = bench(&mut arm, duration)?;
            let after = arm.stats();
            let window = after.since(&before);
            let summary = window.summary(args.rate, spec.bitrate());
            let stopped = arm.stop_reason();
            if json {
                let mut v = serde_json::to_value(&summary)?;
                v["moves"] = moves.into();
                v["bitrate"] = spec.bitrate().into();
                v["stop_reason"] = stopped.clone().into();
                println!("{}", serde_json::to_string(&v)?);
            } else {
                println!(
                    "SYNCs            {} at {} Hz",
                    summary.syncs, summary.rate_hz
                );
                println!("SYNC jitter p50  {:.1} us", summary.sync_jitter_p50_us);
                println!("SYNC jitter p99  {:.1} us", summary.sync_jitter_p99_us);
                println!("SYNC jitter max  {:.1} us", summary.sync_jitter_max_us);
                println!(
                    "bus load         {:.1} % of {} bit/s",
                    summary.bus_load_percent,
                    spec.bitrate()
                );
                println!("late TPDOs       {}", summary.late_feedback);
                println!("cycle thread     {}", summary.scheduling);
                println!("moves            {moves}");
                println!(
                    "bus errors {}, PDO errors {}, EMCY {}",
                    summary.bus_errors, summary.pdo_errors, summary.emergencies
                );
            }
            if let Some(why) = stopped {
                bail!("the arm stopped: {why}");
            }
            Ok(())
        }
    }
}

fn enable(arm: &mut CanArm) -> anyhow::Result<()> {
    arm.enable()?;
    arm.wait(|s| s.enabled || s.protective_stop, Duration::from_secs(5))
        .context("the drives did not reach operation enabled")?;
    if let Some(why) = arm.stop_reason() {
        bail!("the arm stopped: {why}");
    }
    Ok(())
}

fn home(arm: &mut CanArm) -> anyhow::Result<()> {
    enable(arm)?;
    arm.home()?;
    arm.wait_settled(MOVE_TIMEOUT)?;
    Ok(())
}

/// Moves J1 and J2 back and forth by 20 degrees about home until `duration` has passed.
fn bench(arm: &mut CanArm, duration: Duration) -> anyhow::Result<u64> {
    let home = arm.state()?.joints;
    let start = Instant::now();
    let mut moves = 0u64;
    while start.elapsed() < duration {
        let mut q = home;
        let sign = if moves.is_multiple_of(2) { 1.0 } else { -1.0 };
        q[0] += sign * 20f64.to_radians();
        q[1] += sign * 10f64.to_radians();
        arm.move_joints(&q, MANUAL)?;
        arm.wait(|s| s.motion != MotionStatus::Moving, MOVE_TIMEOUT)?;
        if arm.stop_reason().is_some() {
            break;
        }
        moves += 1;
    }
    Ok(moves)
}

fn status(arm: &mut CanArm) -> anyhow::Result<()> {
    let s = arm.state()?;
    let q: Vec<String> = s
        .joints
        .iter()
        .map(|v| format!("{:.3}", v.to_degrees()))
        .collect();
    let p = s.tcp.translation.vector * 1e3;
    println!("cycle time {:.3} s", s.stamp_s);
    println!("joints (deg)    {}", q.join(" "));
    println!("tcp (mm)        {:.2} {:.2} {:.2}", p.x, p.y, p.z);
    println!(
        "motion {:?}, enabled {}, protective stop {}, fault {}",
        s.motion,
        s.enabled,
        s.protective_stop,
        s.fault.map_or("none".into(), |c| format!("0x{c:04X}"))
    );
    if let Some(why) = arm.stop_reason() {
        println!("stopped: {why}");
    }
    Ok(())
}
