//! Every classic method on noise-free synthetic stations, against the truth; the sign-alignment and
//! near-zero-rotation cases.

mod common;

use common::{Protocol, generate};
use handeye::degeneracy::Limits;
use handeye::{Method, Mode, Problem};
use nalgebra::Isometry3;

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.rotation.inverse() * b.rotation).angle(),
        (a.translation.vector - b.translation.vector).norm(),
    )
}

#[test]
fn every_method_recovers_x_from_noise_free_stations() {
    let mut worst = [0.0f64; 7];
    for seed in 0..20 {
        let case = generate(seed, &Protocol::noise_free(8));
        let problem = Problem::new(Mode::EyeInHand, &case.stations);
        for (k, m) in Method::CLASSIC.iter().enumerate() {
            let e = m
                .classic()
                .unwrap()
                .solve(&problem, &Limits::default())
                .unwrap();
            let (dr, dt) = close(&e.x, &case.truth.x);
            worst[k] = worst[k].max(dr).max(dt);
            assert!(
                dr < 1e-8 && dt < 1e-8,
                "seed {seed} {}: {dr:e} rad, {dt:e} m",
                m.name()
            );
            let (dr, dt) = close(&e.w, &case.truth.w);
            assert!(
                dr < 1e-8 && dt < 1e-8,
                "seed {seed} {} W: {dr:e}, {dt:e}",
                m.name()
            );
        }
    }
    println!("worst error of X over 20 seeds (rad or m): {worst:?}");
}

/// Relative rotations near 180 degrees with noise: the quaternions of `A` and `B` can fall on opposite
/// hemispheres; without sign alignment the quaternion methods (Tsai, Park, Horaud, Daniilidis) break.
#[test]
fn half_turn_motions_with_noise_stay_accurate() {
    let protocol = Protocol {
        max_tilt_deg: 60.0,
        max_roll_deg: 180.0,
        ..Protocol::issue(10)
    };
    let mut near_half_turns = 0;
    for m in Method::CLASSIC {
        let mut errs = Vec::new();
        for seed in 0..40 {
            let case = generate(300 + seed, &protocol);
            let problem = Problem::new(Mode::EyeInHand, &case.stations);
            if m == Method::Tsai {
                near_half_turns += problem
                    .motions()
                    .iter()
                    .filter(|mo| mo.a.rotation.angle().to_degrees() > 170.0)
                    .count();
            }
            let e = m
                .classic()
                .unwrap()
                .solve(&problem, &Limits::default())
                .unwrap();
            errs.push(handeye::quality::point_error(&e, &case.truth, 0.5) * 1e3);
        }
        let worst = errs.iter().cloned().fold(0.0, f64::max);
        let med = common::median(errs);
        println!(
            "half turns: {:<10} median {med:.3} mm, worst {worst:.3} mm",
            m.name()
        );
        assert!(
            med < 3.0 && worst < 15.0,
            "{}: median {med} mm, worst {worst} mm",
            m.name()
        );
    }
    println!("motions above 170 deg: {near_half_turns}");
    assert!(near_half_turns > 50, "{near_half_turns}");
}

/// The answer must not depend on the order the stations were recorded in.
#[test]
fn nls_does_not_depend_on_the_station_order() {
    let case = generate(77, &Protocol::issue(12));
    let opts = handeye::nls::Options::default();
    let a = handeye::calibrate(
        &case.stations,
        Mode::EyeInHand,
        Method::Nls,
        &Limits::default(),
        &opts,
    )
    .unwrap();
    let mut reversed = case.stations.clone();
    reversed.reverse();
    reversed.swap(0, 5);
    let b = handeye::calibrate(
        &reversed,
        Mode::EyeInHand,
        Method::Nls,
        &Limits::default(),
        &opts,
    )
    .unwrap();
    let (dr, dt) = close(&a.estimate.x, &b.estimate.x);
    assert!(dr < 1e-9 && dt < 1e-9, "{dr:e} rad, {dt:e} m");
    // The typed result converts a camera point through a flange pose as the controller does.
    assert!(a.camera_in_base().is_none());
    let flange = handeye::Transform::<handeye::Flange, handeye::Base>::from_isometry(
        case.stations[0].gripper_to_base,
    );
    let p = handeye::Point::<handeye::Camera>::new(0.0, 0.0, 0.5);
    let got = handeye::eye_in_hand(&flange, &a.camera_in_flange().unwrap()).apply(&p);
    let want =
        handeye::eye_in_hand(&flange, &handeye::Transform::from_isometry(case.truth.x)).apply(&p);
    assert!(
        got.distance(&want) < 3e-3,
        "{} mm",
        got.distance(&want) * 1e3
    );
    assert!((a.point_error_95.unwrap() - b.point_error_95.unwrap()).abs() < 1e-9);
}

#[test]
fn too_few_stations_and_too_little_rotation_are_refused_with_the_fix() {
    let case = generate(5, &Protocol::noise_free(6));
    let opts = handeye::nls::Options::default();
    for m in std::iter::once(Method::Nls).chain(Method::CLASSIC) {
        let e = handeye::calibrate(
            &case.stations[..2],
            Mode::EyeInHand,
            m,
            &Limits::default(),
            &opts,
        )
        .unwrap_err();
        assert_eq!(
            e,
            handeye::Error::TooFewStations { have: 2, need: 3 },
            "{}",
            m.name()
        );
    }
    // Stations whose flange orientations differ by at most 2 degrees.
    let x = case.truth.x;
    let w = case.truth.w;
    let stations: Vec<handeye::Station> = (0..6)
        .map(|k| {
            let k = k as f64;
            let g = Isometry3::new(
                nalgebra::Vector3::new(0.5 + 0.05 * k, 0.1 * (k % 2.0), 0.4),
                nalgebra::Vector3::new(0.01 * (k % 2.0), 0.01 * (k % 3.0), 3.0 + 0.005 * k),
            );
            handeye::Station {
                gripper_to_base: g,
                target_to_camera: x.inverse() * g.inverse() * w,
            }
        })
        .collect();
    let e = handeye::calibrate(
        &stations,
        Mode::EyeInHand,
        Method::Tsai,
        &Limits::default(),
        &opts,
    )
    .unwrap_err();
    match &e {
        handeye::Error::Degenerate(handeye::Degeneracy::TooLittleRotation {
            largest_deg, ..
        }) => {
            assert!(*largest_deg < 3.0, "{largest_deg}");
            assert!(e.to_string().contains("rotate the flange"), "{e}");
        }
        other => panic!("{other}"),
    }
}
