//! Calibration files: the ZED factory conf (T = [-Baseline, TY, TZ], R = Rodrigues [RX, CV, RZ]),
//! OpenCV FileStorage YAML both ways with OpenCV itself (python3-opencv, same run), ROS camera_info and
//! TOML round trips, and clear errors on bad files.

mod calib_common;

use drivers::camera::StereoCalibration;
use drivers::camera::files::{self, Format, ZedResolution};
use nalgebra::Vector3;
use perception::Rectification;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("harvester-calib-files-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn close(a: &StereoCalibration, b: &StereoCalibration) {
    for (x, y) in [(&a.left, &b.left), (&a.right, &b.right)] {
        assert_eq!((x.width, x.height), (y.width, y.height));
        for (p, q) in [(x.fx, y.fx), (x.fy, y.fy), (x.cx, y.cx), (x.cy, y.cy)] {
            assert!((p - q).abs() < 1e-9, "{p} vs {q}");
        }
        let (d, e) = (x.distortion, y.distortion);
        assert!((d.k1 - e.k1).abs() + (d.k2 - e.k2).abs() + (d.p1 - e.p1).abs() < 1e-12);
        assert!((d.p2 - e.p2).abs() + (d.k3 - e.k3).abs() < 1e-12);
    }
    assert!((a.rotation.matrix() - b.rotation.matrix()).norm() < 1e-12);
    assert!((a.translation - b.translation).norm() < 1e-9);
}

fn error_of(path: &Path) -> String {
    files::load(path, Some(ZedResolution::Hd))
        .expect_err("bad file accepted")
        .to_string()
}

#[test]
fn zed_conf_uses_minus_baseline_ty_tz_and_the_rodrigues_vector_of_the_resolution() {
    let cal = files::load(
        &calib_common::data("SN8452341.conf"),
        Some(ZedResolution::Hd),
    )
    .unwrap();
    assert!((cal.translation - Vector3::new(-0.119978, 0.0259812e-3, 0.0158877e-3)).norm() < 1e-12);
    let om = Vector3::new(-0.000916611, 0.00623976, 0.000770041);
    assert!((cal.rotation.scaled_axis() - om).norm() < 1e-12);
    assert_eq!((cal.left.width, cal.left.height), (1280, 720));
    assert_eq!((cal.left.fx, cal.right.cy), (701.88, 359.3135));
    assert_eq!(cal.right.distortion.p1, 0.000164482);

    let vga = files::load(
        &calib_common::data("SN8452341.conf"),
        Some(ZedResolution::Vga),
    )
    .unwrap();
    assert_eq!(
        (vga.left.width, vga.left.height, vga.left.fx),
        (672, 376, 350.94)
    );

    // The original ZED's file: BaseLine, k1/k2 only, no TY/TZ (0).
    let old = files::load(&calib_common::data("SN1267.conf"), Some(ZedResolution::Hd)).unwrap();
    assert_eq!(old.translation, Vector3::new(-0.12, 0.0, 0.0));
    assert_eq!(
        (old.left.distortion.k2, old.left.distortion.p1),
        (0.0240596, 0.0)
    );
    assert!(
        (old.rotation.scaled_axis() - Vector3::new(0.00388714, 0.0223798, -0.00139603)).norm()
            < 1e-12
    );
    // The rectified baseline is horizontal and positive, the views not swapped.
    let rect = Rectification::new(&cal);
    assert!(rect.p2[(0, 3)] < 0.0 && (rect.baseline - 0.119978).abs() < 1e-6);
}

#[test]
fn bad_zed_files_are_named_with_what_is_wrong() {
    let text = std::fs::read_to_string(calib_common::data("SN8452341.conf")).unwrap();
    // No HD sections.
    let no_hd: String = text
        .split('[')
        .filter(|s| !s.starts_with("LEFT_CAM_HD") && !s.starts_with("RIGHT_CAM_HD"))
        .collect::<Vec<_>>()
        .join("[");
    let p = scratch("SN1_no_hd.conf");
    std::fs::write(&p, no_hd).unwrap();
    let e = error_of(&p);
    assert!(
        e.contains("SN1_no_hd.conf") && e.contains("LEFT_CAM_HD") && e.contains("2K, FHD, VGA"),
        "{e}"
    );
    // Truncated inside [STEREO].
    let p = scratch("SN2_cut.conf");
    std::fs::write(&p, &text[..text.find("TZ=").unwrap()]).unwrap();
    let e = error_of(&p);
    assert!(
        e.contains("SN2_cut.conf") && e.contains("RX_HD") && e.contains("truncated"),
        "{e}"
    );
    // Cut in the middle of a key.
    let p = scratch("SN3_cut.conf");
    std::fs::write(&p, &text[..text.find("fy=").unwrap() + 1]).unwrap();
    let e = error_of(&p);
    assert!(e.contains("SN3_cut.conf") && e.contains("key=value"), "{e}");
    // Not a number.
    let p = scratch("SN4_nan.conf");
    std::fs::write(&p, text.replacen("fx=701.88", "fx=seven", 1)).unwrap();
    let e = error_of(&p);
    assert!(
        e.contains("SN4_nan.conf") && e.contains("not a number"),
        "{e}"
    );
    // Missing file.
    let e = error_of(&scratch("SN5_missing.conf"));
    assert!(
        e.contains("SN5_missing.conf") && e.contains("cannot read"),
        "{e}"
    );
}

#[test]
fn opencv_yaml_is_read_and_written_as_opencv_does() {
    let cal = files::load(
        &calib_common::data("SN8452341.conf"),
        Some(ZedResolution::Hd),
    )
    .unwrap();
    let ours = scratch("ours.yml");
    files::save(&ours, &cal, Format::OpencvYaml).unwrap();
    close(&files::load(&ours, None).unwrap(), &cal);

    // OpenCV reads our file and writes it back through cv::FileStorage; we read OpenCV's.
    let theirs = scratch("theirs.yml");
    let code = "import sys, cv2\n\
        i = cv2.FileStorage(sys.argv[1], cv2.FILE_STORAGE_READ)\n\
        o = cv2.FileStorage(sys.argv[2], cv2.FILE_STORAGE_WRITE)\n\
        o.write('image_width', int(i.getNode('image_width').real()))\n\
        o.write('image_height', int(i.getNode('image_height').real()))\n\
        [o.write(k, i.getNode(k).mat()) for k in ['M1', 'D1', 'M2', 'D2', 'R', 'T']]\n\
        o.release()\n\
        print(i.getNode('M1').mat()[0, 0])\n";
    let printed = calib_common::run_python(
        &["-c", code, ours.to_str().unwrap(), theirs.to_str().unwrap()],
        "",
    );
    assert_eq!(printed.as_f64(), Some(701.88));
    let text = std::fs::read_to_string(&theirs).unwrap();
    assert!(text.starts_with("%YAML:1.0") && text.contains("!!opencv-matrix"));
    let back = files::load(&theirs, None).unwrap();
    close(
        &StereoCalibration {
            id: back.id.clone(),
            ..cal.clone()
        },
        &back,
    );

    // A truncated file is named, with what is missing.
    let cut = scratch("cut.yml");
    std::fs::write(&cut, &text[..text.rfind("data").unwrap() + 10]).unwrap();
    let e = files::load(&cut, None).unwrap_err().to_string();
    assert!(
        e.contains("cut.yml") && e.contains("matrix T: data is cut off"),
        "{e}"
    );
}

#[test]
fn ros_camera_info_and_toml_round_trip() {
    let cal = files::load(
        &calib_common::data("SN8452341.conf"),
        Some(ZedResolution::Hd),
    )
    .unwrap();
    let rect = Rectification::new(&cal);
    let written = files::ros::write_pair(
        &scratch("zed.yaml"),
        &cal,
        [rect.r1.matrix(), rect.r2.matrix()],
        [&rect.p1, &rect.p2],
    )
    .unwrap();
    assert!(written[0].ends_with("zed_left.yaml") && written[1].ends_with("zed_right.yaml"));
    let back = files::load(&written[0], None).unwrap();
    close(
        &back,
        &StereoCalibration {
            id: back.id.clone(),
            ..cal.clone()
        },
    );
    assert_eq!(back.id, cal.id);

    let toml = scratch("zed.toml");
    files::save(&toml, &cal, Format::Toml).unwrap();
    close(&files::load(&toml, None).unwrap(), &cal);
    std::fs::write(&toml, "id = \"x\"\n[left]\nwidth = 1280\n").unwrap();
    let e = files::load(&toml, None).unwrap_err().to_string();
    assert!(e.contains("zed.toml") && e.contains("missing"), "{e}");
}
