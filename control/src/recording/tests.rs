//! The recorder's file: written, read back, cut short and repaired.

use super::read::{repair, scan};
use super::*;
use drivers::arm::{ArmModel, MotionStatus};
use handeye::Point;

fn state(t: f64) -> ArmState {
    let model = ArmModel::default_700mm();
    let joints = model.home;
    ArmState {
        stamp_s: t,
        joints,
        joint_velocities: [0.0; 6],
        flange: model.forward_flange(&joints),
        tcp: model.forward_flange(&joints),
        motion: MotionStatus::Settled,
        fault: None,
        estop: false,
        protective_stop: false,
        enabled: true,
        homed: true,
    }
}

fn setup(path: &Path) -> Setup {
    Setup {
        path: path.to_path_buf(),
        origin_ns: 0,
        camera: RectifiedCamera::of(&perception::Rectification::new(
            &StereoCalibration::zed2_hd(),
        )),
        attachments: vec![("a.txt".into(), "text/plain".into(), b"hello".to_vec())],
        run: BTreeMap::from([("crop".into(), "tomato".into())]),
        truth: vec![[0.5, 0.0, 0.4]],
        arm_period_s: 0.0,
        view: None,
        imu: false,
    }
}

#[test]
fn a_live_view_listens_where_asked_and_a_taken_port_is_the_recordings_error() {
    let mut first = setup(&tmp("view-a.mcap"));
    first.view = Some("127.0.0.1:0".parse().unwrap());
    let a = Recording::start(first).unwrap();
    let at = a.view_addr().expect("a view");
    assert!(at.ip().is_loopback() && at.port() != 0, "{at}");
    let mut second = setup(&tmp("view-b.mcap"));
    second.view = Some(at);
    let e = Recording::start(second)
        .err()
        .expect("the port is taken")
        .to_string();
    assert!(
        e.contains(&format!("live view: cannot listen on {at}")),
        "{e}"
    );
    a.finish(None).unwrap();
    assert_eq!(
        Recording::start(setup(&tmp("view-c.mcap")))
            .unwrap()
            .view_addr(),
        None
    );
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn capture(t: f64) -> CaptureRecord {
    let cal = StereoCalibration::zed2_hd();
    let (w, h) = (cal.left.width, cal.left.height);
    CaptureRecord {
        t,
        crop: Crop::Tomato,
        expected: Some(Expected {
            centre: Point::new(0.01, 0.02, 0.3),
            radius: 0.03,
        }),
        left: RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7])),
        right: RgbImage::new(w, h),
        found: Ok(Vec::new()),
        flange: Isometry3::identity(),
    }
}

#[test]
fn a_recording_reads_back_complete_with_every_topic_attachment_and_metadata() {
    let path = tmp("complete.mcap");
    let rec = Recording::start(setup(&path)).unwrap();
    let r = rec.recorder();
    for i in 0..10 {
        r.arm(i as f64 * 0.01, &state(i as f64 * 0.01));
    }
    r.capture(capture(0.05));
    r.log(0.06, LogTopic::Supervisor, Level::Warning, "refused");
    r.attempt(AttemptRecord {
        t: 0.07,
        index: 0,
        estimate: [0.5, 0.001, 0.4],
        covariance: Some(Matrix3::from_diagonal(&nalgebra::Vector3::new(
            1e-6, 4e-6, 9e-6,
        ))),
        radius: Some(0.03),
        outcome: "picked".into(),
        cycle_s: Some(3.5),
    });
    let written = rec.finish(Some("{\"ended\":\"done\"}".into())).unwrap();
    let c = scan(&path).unwrap();
    assert!(c.is_complete(), "{:?}", c.damage);
    assert_eq!(written.messages as usize, c.messages.len());
    let count = |t: &str| c.messages_on(t).count();
    assert_eq!(count(topics::JOINTS), 10);
    assert_eq!(count(topics::TCP), 10);
    assert_eq!(count(topics::LEFT_IMAGE), 1);
    assert_eq!(count(topics::PERCEPTION), 1);
    assert_eq!(count(topics::TARGETS), 1);
    assert_eq!(count(topics::SUPERVISOR), 1);
    assert_eq!(c.attachment("a.txt").unwrap().data, b"hello");
    assert_eq!(c.metadata(topics::RUN_METADATA).unwrap()["crop"], "tomato");
    let s = summary::Summary::of(&c);
    assert_eq!((s.targets, s.picked, s.refusals), (1, 1, 1));
    assert_eq!(s.ended.as_deref(), Some("done"));
    // The PNG is lossless: the very pixels come back.
    let left = c.messages_on(topics::LEFT_IMAGE).next().unwrap();
    let msg: foxglove::schemas::CompressedImage = foxglove::Decode::decode(&left.data[..]).unwrap();
    let back = image::load_from_memory(&msg.data).unwrap().to_rgb8();
    assert_eq!(back, capture(0.0).left);
}

#[test]
fn a_file_cut_short_keeps_every_flushed_message_and_repairs_to_a_complete_copy() {
    let path = tmp("cut.mcap");
    let rec = Recording::start(setup(&path)).unwrap();
    let r = rec.recorder();
    for i in 0..100 {
        r.arm(i as f64 * 0.01, &state(0.0));
    }
    r.flush();
    // Flushed: on disk whatever happens next. Wait for the thread to have written it.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while scan(&path).unwrap().messages.len() < 200 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    for i in 100..110 {
        r.arm(i as f64 * 0.01, &state(0.0));
    }
    // The writer killed now: what is on disk, cut inside its last (unflushed) record.
    let bytes = std::fs::read(&path).unwrap();
    let cut = tmp("cut-copy.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 3]).unwrap();
    rec.finish(None).unwrap();

    let c = scan(&cut).unwrap();
    assert!(c.damage.is_some());
    assert!(c.messages.len() >= 200, "{} messages", c.messages.len());
    let out = tmp("repaired.mcap");
    repair(&c, &out).unwrap();
    let back = scan(&out).unwrap();
    assert!(back.is_complete(), "{:?}", back.damage);
    assert_eq!(back.messages, c.messages);
    assert_eq!(back.attachments, c.attachments);
    // And the summary-based reader of the mcap crate accepts it.
    let bytes = std::fs::read(&out).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some());
}

#[test]
fn a_folder_that_cannot_be_written_and_a_full_disk_are_errors_naming_the_file() {
    let e = Recording::start(setup(Path::new("/dev/null/x.mcap")))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.starts_with("recording /dev/null/x.mcap: cannot create it"),
        "{e}"
    );
    let e = Recording::start(setup(Path::new("/dev/full")))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("/dev/full") && e.contains("No space left"),
        "{e}"
    );
}

#[test]
fn a_file_that_is_not_mcap_is_refused() {
    let path = tmp("not.mcap");
    std::fs::write(&path, "hello").unwrap();
    let e = scan(&path).unwrap_err().to_string();
    assert!(e.contains("not an MCAP file"), "{e}");
}

#[test]
fn utc_stamps_are_civil_dates() {
    assert_eq!(utc_stamp(0), "19700101T000000Z");
    assert_eq!(utc_stamp(1_798_000_000), "20261223T042640Z");
}

#[test]
fn the_ellipsoid_has_the_covariance_axes_at_two_sigma() {
    let cov = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e-6, 4e-6, 9e-6));
    let (mut len, _) = topics::ellipsoid(&cov);
    len.sort_by(f64::total_cmp);
    for (l, s) in len.iter().zip([1e-3, 2e-3, 3e-3]) {
        assert!((l - 4.0 * s).abs() < 1e-12, "{len:?}");
    }
}
