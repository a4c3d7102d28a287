//! The cell over its real links, in this process: the host's serial driver moves the arm through
//! the pty, the host's GigE stereo client (`GigeStereo`, software trigger) takes pairs from the two
//! cameras on loopback, and what the cameras stream is what the rig sees from the arm's pose.

use clap::Parser;
use drivers::arm::link::LinkConfig;
use drivers::arm::serial::SerialArm;
use drivers::arm::{Arm, ArmModel, MotionLimits};
use drivers::camera::gige::GigeStereo;
use drivers::camera::{CameraError, StereoCalibration, StereoCamera, StereoFrame};
use drivers::effector::{EndEffector, ToolAction, ToolStatus};
use firmware_stub::cell::{Cell, CellArgs};
use firmware_stub::render::{IdMap, RenderOptions, StereoRenderer};
use firmware_stub::world::{RowConfig, World};
use image::RgbImage;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// One cell at a time: each renders on every core, and a render of the other test at full
/// priority beside an enabled arm could starve this one's heartbeat into a watchdog stop.
static ONE_CELL: Mutex<()> = Mutex::new(());

fn one_cell() -> MutexGuard<'static, ()> {
    ONE_CELL.lock().unwrap_or_else(|p| p.into_inner())
}

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    cell: CellArgs,
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free loopback port")
        .port()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("harvester-cell-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Mean absolute difference of two images of one size, grey levels.
fn mad(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let sum: u64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| u64::from(x.abs_diff(*y)))
        .sum();
    sum as f64 / a.as_raw().len() as f64
}

/// The next pair; a pair refused as unsynchronised (a loaded host delayed one trigger) is
/// triggered again.
fn pair(rig: &mut GigeStereo) -> StereoFrame {
    for _ in 0..3 {
        match rig.next_pair() {
            Ok(p) => return p,
            Err(CameraError::Unsynchronised(skew)) => eprintln!("pair refused, {skew:.4} s apart"),
            Err(e) => panic!("pair: {e}"),
        }
    }
    panic!("three pairs in a row unsynchronised");
}

/// The TCP at `mm` (base frame) with the tool along base +x: control's scan orientation.
fn tool_along_x(mm: [f64; 3]) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(mm[0] * 1e-3, mm[1] * 1e-3, mm[2] * 1e-3),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Where a test's cell lives: its folder, the arm's pty link and the two cameras' ports.
struct Links {
    dir: PathBuf,
    link: PathBuf,
    lp: u16,
    rp: u16,
}

/// A cell on the flange mount 0 100 -100 mm (no rotation), seed 7, motion 20x, one sample a pixel.
fn start(name: &str) -> (Cell, Links) {
    let dir = temp_dir(name);
    let link = dir.join("arm");
    let (lp, rp) = (free_port(), free_port());
    let cli = Cli::parse_from([
        "cell",
        "--arm-pty",
        link.to_str().unwrap(),
        "--cameras",
        &format!("127.0.0.1:{lp},127.0.0.1:{rp}"),
        "--mount-mm",
        "0",
        "100",
        "-100",
        "--mount-rpy-deg",
        "0",
        "0",
        "0",
        "--seed",
        "7",
        "--time-scale",
        "20",
        "--supersample",
        "1",
    ]);
    let cell = Cell::start(&cli.cell).unwrap();
    (cell, Links { dir, link, lp, rp })
}

#[test]
fn a_triggered_pair_shows_the_row_from_where_the_arm_holds_the_camera() {
    let _turn = one_cell();
    let (cell, Links { dir, link, lp, rp }) = start("pair");
    let [arm_line, left_line, right_line] = cell.links();
    assert!(arm_line.starts_with("arm: /dev/pts/"), "{arm_line}");
    assert!(arm_line.ends_with(&format!("-> {}", link.display())));
    assert_eq!(left_line, format!("camera left: 127.0.0.1:{lp}"));
    assert_eq!(right_line, format!("camera right: 127.0.0.1:{rp}"));

    let model = ArmModel::default_700mm();
    let mut arm = SerialArm::connect(link.to_str().unwrap(), model.clone(), LinkConfig::default())
        .expect("the host's serial driver opens the cell's arm link");
    arm.enable().unwrap();
    arm.home().unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    let limits = MotionLimits {
        velocity: 1.0,
        acceleration: 2.0,
    };
    let scan = model
        .inverse(&tool_along_x([300.0, 0.0, 560.0]), &model.home)
        .unwrap();
    arm.move_joints(&scan, limits).unwrap();
    let at_scan = arm.wait_settled(Duration::from_secs(60)).unwrap();

    let calibration = StereoCalibration::zed2_hd();
    let mut rig = GigeStereo::open(
        format!("127.0.0.1:{lp}").parse().unwrap(),
        format!("127.0.0.1:{rp}").parse().unwrap(),
        &[],
        calibration.clone(),
        0.020,
        // A pair is rendered after its trigger: hundreds of ms, seconds on a loaded host.
        Duration::from_secs(60),
    )
    .unwrap();
    let a = pair(&mut rig);
    assert_eq!(a.left.dimensions(), (1280, 720));
    assert_eq!(a.right.dimensions(), (1280, 720));
    assert!(mad(&a.left, &a.right) > 5.0, "two eyes, two views");
    // Pan the camera by turning J1, and take two pairs there.
    let mut panned = scan;
    panned[0] += 0.1;
    arm.move_joints(&panned, limits).unwrap();
    let at_panned = arm.wait_settled(Duration::from_secs(60)).unwrap();
    let b = pair(&mut rig);
    let c = pair(&mut rig);
    drop(rig);
    drop(arm);
    let (verdict, ended) = cell.stop();
    ended.unwrap();

    // The images are the renders of the row from flange * mount at each pose, up to the sensor
    // noise of two renders (sigma 1.5 each).
    let world = World::generate(&RowConfig::new(drivers::crop::Crop::Tomato, 12, 7)).unwrap();
    let renderer = StereoRenderer::new(
        calibration,
        RenderOptions {
            supersample: 1,
            ..RenderOptions::default()
        },
    );
    let mount = Isometry3::translation(0.0, 0.1, -0.1);
    let view = |flange: &Isometry3<f64>| renderer.render(&world, &(flange * mount), 99);
    let (scan_view, panned_view) = (view(&at_scan.flange), view(&at_panned.flange));
    let noise = mad(&b.left, &c.left);
    assert!(noise < 3.0, "the same pose twice: {noise}");
    for (got, want, other) in [
        (&a.left, &scan_view.left, &panned_view.left),
        (&a.right, &scan_view.right, &panned_view.right),
        (&b.left, &panned_view.left, &scan_view.left),
        (&b.right, &panned_view.right, &scan_view.right),
    ] {
        let (near, far) = (mad(got, want), mad(got, other));
        assert!(near < 3.0, "not the view from the arm's pose: {near}");
        assert!(
            far > 5.0 * near,
            "the other pose looks the same: {far} vs {near}"
        );
    }
    // The referee saw the homing (a move to where the arm already was is no motion) and the two
    // moves, in a cell with no envelope: nothing judged unsafe.
    assert_eq!(verdict.total_motions, 2, "{:?}", verdict.motions);
    assert_eq!(verdict.unsafe_motions.count, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Mean absolute difference of two images over the pixels that `ids` shows as target `id`.
fn mad_over(a: &RgbImage, b: &RgbImage, ids: &IdMap, id: usize) -> f64 {
    let (mut sum, mut n) = (0u64, 0u64);
    for (i, &k) in ids.ids.iter().enumerate() {
        if k as usize == id + 1 {
            for c in 0..3 {
                sum += u64::from(a.as_raw()[3 * i + c].abs_diff(b.as_raw()[3 * i + c]));
            }
            n += 3;
        }
    }
    assert!(n > 0, "target {id} is not in the view");
    sum as f64 / n as f64
}

/// Waits until the tool's action has ended; its status then.
fn tool_outcome(tool: &mut impl EndEffector) -> ToolStatus {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match tool.status().unwrap() {
            ToolStatus::Busy(_) if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(10));
            }
            s => return s,
        }
    }
}

#[test]
fn a_grasp_at_a_true_centre_takes_the_target_out_of_the_picture_and_a_miss_takes_nothing() {
    let _turn = one_cell();
    let (cell, Links { dir, link, lp, rp }) = start("pick");
    let model = ArmModel::default_700mm();
    let limits = MotionLimits {
        velocity: 1.0,
        acceleration: 2.0,
    };
    let scan = model
        .inverse(&tool_along_x([300.0, 0.0, 560.0]), &model.home)
        .unwrap();
    // The row as the cell made it, seen from the scan pose; the target: the one the left view
    // shows most of, among those the tool reaches along base +x. Rendered before the drives are
    // enabled: a render on every core of this process could starve the host's heartbeat.
    let world = World::generate(&RowConfig::new(drivers::crop::Crop::Tomato, 12, 7)).unwrap();
    let calibration = StereoCalibration::zed2_hd();
    let renderer = StereoRenderer::new(
        calibration.clone(),
        RenderOptions {
            supersample: 1,
            ..RenderOptions::default()
        },
    );
    let camera = model.forward_flange(&scan) * Isometry3::translation(0.0, 0.1, -0.1);
    let seen = renderer.render(&world, &camera, 99);
    let mut shown: Vec<(usize, usize)> = world
        .targets()
        .iter()
        .map(|t| {
            let n = seen
                .left_ids
                .ids
                .iter()
                .filter(|&&k| k as usize == t.id + 1)
                .count();
            (n, t.id)
        })
        .collect();
    shown.sort_unstable_by(|a, b| b.cmp(a));
    let (id, at_target) = shown
        .iter()
        .find_map(|&(_, id)| {
            let c = world.targets()[id].centre * 1e3;
            model
                .inverse(&tool_along_x([c.x, c.y, c.z]), &scan)
                .ok()
                .map(|q| (id, q))
        })
        .expect("a visible target the tool reaches");

    let mut arm =
        SerialArm::connect(link.to_str().unwrap(), model.clone(), LinkConfig::default()).unwrap();
    arm.enable().unwrap();
    arm.home().unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    arm.move_joints(&scan, limits).unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    let mut rig = GigeStereo::open(
        format!("127.0.0.1:{lp}").parse().unwrap(),
        format!("127.0.0.1:{rp}").parse().unwrap(),
        &[],
        calibration,
        0.020,
        Duration::from_secs(60),
    )
    .unwrap();
    let before = pair(&mut rig);

    arm.move_joints(&at_target, limits).unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    let mut tool = arm.tool_handle();
    tool.command(ToolAction::Grasp).unwrap();
    assert_eq!(tool_outcome(&mut tool), ToolStatus::Done(ToolAction::Grasp));
    arm.move_joints(&scan, limits).unwrap();
    arm.wait_settled(Duration::from_secs(60)).unwrap();
    // Nothing within reach of the scan pose: the cut takes nothing.
    tool.command(ToolAction::Cut).unwrap();
    assert!(matches!(
        tool_outcome(&mut tool),
        ToolStatus::Failed(ToolAction::Cut, _)
    ));
    let after = pair(&mut rig);
    drop(rig);
    drop(tool);
    drop(arm);
    let (verdict, ended) = cell.stop();
    ended.unwrap();

    // Where the target was, the cameras showed it before and show what was behind it after.
    let mut picked = world.clone();
    assert!(picked.pick(id));
    let gone = renderer.render(&picked, &camera, 99);
    let ids = &seen.left_ids;
    let was_there = mad_over(&before.left, &seen.left, ids, id);
    let is_gone = mad_over(&after.left, &gone.left, ids, id);
    let still_there = mad_over(&after.left, &seen.left, ids, id);
    eprintln!(
        "target {id}: {} px; before vs its render {was_there:.2}, after vs the render without it \
         {is_gone:.2}, after vs the render with it {still_there:.2} (mean grey levels)",
        ids.ids.iter().filter(|&&k| k as usize == id + 1).count()
    );
    assert!(was_there < 4.0 && is_gone < 4.0, "{was_there} {is_gone}");
    assert!(
        still_there > 4.0 * is_gone.max(1.0),
        "the taken target is still in the picture: {still_there} vs {is_gone}"
    );
    // The referee: one pick, the TCP on the target's true centre; one miss.
    assert_eq!(verdict.picks.succeeded.len(), 1, "{:?}", verdict.picks);
    assert_eq!(verdict.picks.succeeded[0].target, Some(id));
    assert!(verdict.picks.succeeded[0].error_mm.unwrap() < 0.01);
    assert_eq!(verdict.picks.failed.len(), 1);
    assert_eq!(verdict.picks.failed[0].action, "cut");
    let _ = std::fs::remove_dir_all(&dir);
}
