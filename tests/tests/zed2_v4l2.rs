//! The emulated ZED 2 (`firmware_stub zed2`) against Debian's V4L2 tools, `v4l2-ctl` and
//! `v4l2-compliance` (package v4l-utils, installed by scripts/deps.d/zed2.sh), run through the
//! emulator's LD_PRELOAD shim: the tools make their real calls (open, ioctl, mmap, poll, select)
//! and the emulator answers them as uvcvideo would.

mod zed2;

use drivers::camera::files::ZedResolution;
use drivers::camera::zed2::mode::{Mode, frame_rates};
use firmware_stub::zed2::frames::{STAMP_BITS, STAMP_BLOCK};
use std::collections::BTreeMap;

fn v4l2_ctl(cam: &zed2::Emulated, args: &[&str]) -> String {
    let mut c = cam.command("v4l2-ctl");
    c.arg("-d").arg(&cam.video).args(args);
    let (ok, out) = zed2::run_tool(c, "v4l-utils");
    assert!(ok, "v4l2-ctl {args:?} failed:\n{out}");
    out
}

#[test]
fn v4l2_ctl_lists_every_mode_of_the_zed2() {
    let cam = zed2::start(&[]);
    let out = v4l2_ctl(&cam, &["--list-formats-ext"]);
    assert!(out.contains("'YUYV' (YUYV 4:2:2)"), "{out}");
    // Size -> the frame rates listed under it, in order.
    let mut listed: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    let mut size = String::new();
    for line in out.lines().map(str::trim) {
        if let Some(s) = line.strip_prefix("Size: Discrete ") {
            size = s.to_string();
            listed.insert(size.clone(), Vec::new());
        } else if let Some(i) = line.strip_prefix("Interval: Discrete ") {
            let fps = i
                .split('(')
                .nth(1)
                .and_then(|f| f.split('.').next())
                .expect("(N.000 fps)");
            listed
                .get_mut(&size)
                .expect("an interval under a size")
                .push(fps.parse().unwrap());
        }
    }
    let expected: BTreeMap<String, Vec<u32>> = ZedResolution::ALL
        .into_iter()
        .map(|r| {
            let (w, h) = Mode {
                resolution: r,
                fps: 15,
            }
            .frame_size();
            (format!("{w}x{h}"), frame_rates(r).to_vec())
        })
        .collect();
    assert_eq!(listed, expected, "{out}");
    assert_eq!(listed.get("2560x720"), Some(&vec![60, 30, 15]));
}

#[test]
fn v4l2_ctl_reads_and_writes_the_controls() {
    let cam = zed2::start(&[]);
    let out = v4l2_ctl(
        &cam,
        &[
            "--get-ctrl",
            "gain,gain_automatic,white_balance_temperature",
        ],
    );
    assert!(
        out.contains("gain: 50") && out.contains("gain_automatic: 1"),
        "{out}"
    );
    assert!(out.contains("white_balance_temperature: 4600"), "{out}");
    v4l2_ctl(&cam, &["--set-ctrl", "gain=70"]);
    let out = v4l2_ctl(&cam, &["--get-ctrl", "gain,gain_automatic"]);
    // A manual gain turns the automatic exposure and gain off, as the camera does.
    assert!(
        out.contains("gain: 70") && out.contains("gain_automatic: 0"),
        "{out}"
    );
    // Out of range: clamped to the range, as the kernel's control framework does.
    v4l2_ctl(&cam, &["--set-ctrl", "gain=300"]);
    assert!(v4l2_ctl(&cam, &["--get-ctrl", "gain"]).contains("gain: 100"));
}

/// The sequence number stamped into row 0 of one eye of a YUYV frame `eye_width` wide.
fn stamp(frame: &[u8], eye_width: usize, eye: usize) -> u32 {
    (0..STAMP_BITS).fold(0, |acc, bit| {
        let px = eye * eye_width + bit * STAMP_BLOCK + STAMP_BLOCK / 2;
        (acc << 1) | u32::from(frame[2 * px] > 128)
    })
}

#[test]
fn v4l2_ctl_streams_100_frames_by_mmap() {
    let cam = zed2::start(&[]);
    let file = cam.root.join("frames.yuv");
    let out = v4l2_ctl(
        &cam,
        &[
            "--set-fmt-video",
            "width=1344,height=376",
            "--set-parm",
            "100",
            "--stream-mmap",
            "--stream-count",
            "100",
            "--stream-to",
            file.to_str().unwrap(),
        ],
    );
    let data = std::fs::read(&file).unwrap();
    let frame = 1344 * 376 * 2;
    assert_eq!(data.len(), 100 * frame, "{out}");
    let mut last = None;
    for f in data.chunks_exact(frame) {
        let (l, r) = (stamp(f, 672, 0), stamp(f, 672, 1));
        assert_eq!(l, r, "both eyes of one buffer come from one exposure");
        assert!(last.is_none_or(|p| l > p), "frame {l} after {last:?}");
        last = Some(l);
    }
}

/// v4l2-compliance's "Total for DRIVER device NODE: N, Succeeded: N, Failed: N, Warnings: N".
fn totals(out: &str) -> [u32; 4] {
    let line = out
        .lines()
        .find(|l| l.starts_with("Total for "))
        .unwrap_or_else(|| panic!("no totals in:\n{out}"));
    let numbers: Vec<u32> = line
        .split(", ")
        .map(|p| p.rsplit(": ").next().and_then(|v| v.trim().parse().ok()))
        .collect::<Option<_>>()
        .unwrap_or_else(|| panic!("unreadable totals {line:?}"));
    numbers
        .try_into()
        .unwrap_or_else(|_| panic!("not four totals in {line:?}"))
}

#[test]
fn v4l2_compliance_passes_with_streaming() {
    let cam = zed2::start(&[]);
    let mut c = cam.command("v4l2-compliance");
    c.arg("-d").arg(&cam.video).args(["-s", "10"]);
    let (_, out) = zed2::run_tool(c, "v4l-utils");
    let [total, ok, failed, warnings] = totals(&out);
    println!(
        "v4l2-compliance -s 10: {total} tests, {ok} succeeded, {failed} failed, {warnings} warnings"
    );
    assert_eq!(failed, 0, "{out}");
    assert_eq!(ok, total, "{out}");
    // The one warning: VIDIOC_CREATE_BUFS, which the emulator does not offer (REQBUFS does it all).
    assert!(warnings <= 1, "{out}");
    assert!(
        out.contains("test MMAP (select): OK") && out.contains("test MMAP (epoll): OK"),
        "{out}"
    );
}
