//! The synthetic protocol of issue 7 over 100 seeds: accuracy of `nls` against the classic methods,
//! rejection of a mis-paired station, coverage of the reported 95 % point error, and refusal of
//! parallel rotation axes. The figures are printed (`--nocapture`) and asserted against the issue's.

mod common;

use common::{Protocol, generate, median, rotation_error_deg};
use handeye::degeneracy::Limits;
use handeye::nls::Options;
use handeye::quality::point_error;
use handeye::{Degeneracy, Error, Method, Mode, calibrate};

const SEEDS: u64 = 100;

struct Figures {
    point_mm: Vec<f64>,
    rot_deg: Vec<f64>,
}

fn run(
    method: Method,
    protocol: &Protocol,
) -> (Figures, Vec<handeye::Calibration>, Vec<common::Case>) {
    let mut f = Figures {
        point_mm: Vec::new(),
        rot_deg: Vec::new(),
    };
    let mut cals = Vec::new();
    let mut cases = Vec::new();
    for seed in 0..SEEDS {
        let case = generate(1000 + seed, protocol);
        let cal = calibrate(
            &case.stations,
            Mode::EyeInHand,
            method,
            &Limits::default(),
            &Options::default(),
        )
        .unwrap_or_else(|e| panic!("seed {seed} {}: {e}", method.name()));
        f.point_mm
            .push(point_error(&cal.estimate, &case.truth, 0.5) * 1e3);
        f.rot_deg
            .push(rotation_error_deg(&cal.estimate, &case.truth));
        cals.push(cal);
        cases.push(case);
    }
    (f, cals, cases)
}

/// Prints every method's medians; returns `nls`'s run.
fn table(
    protocol: &Protocol,
    label: &str,
) -> (Figures, Vec<handeye::Calibration>, Vec<common::Case>) {
    let mut nls = None;
    for m in std::iter::once(Method::Nls).chain(Method::CLASSIC) {
        let (f, cals, cases) = run(m, protocol);
        let (p, r) = (median(f.point_mm.clone()), median(f.rot_deg.clone()));
        println!(
            "{label}: {:<10} median point error at 0.5 m {p:7.3} mm, rotation {r:6.3} deg",
            m.name()
        );
        if m == Method::Nls {
            nls = Some((f, cals, cases));
        }
    }
    nls.unwrap()
}

#[test]
fn ten_stations_nls_within_the_issue_figures_and_its_95_percent_error_covers() {
    let protocol = Protocol::issue(10);
    let (f, cals, _) = table(&protocol, "10 stations");
    let (p, r) = (median(f.point_mm.clone()), median(f.rot_deg));
    assert!(p <= 1.0, "nls median point error {p} mm");
    assert!(r <= 0.23, "nls median rotation error {r} deg");
    let covered = f
        .point_mm
        .iter()
        .zip(&cals)
        .filter(|(e, c)| **e <= c.point_error_95.unwrap() * 1e3)
        .count();
    let rate = covered as f64 / SEEDS as f64;
    let reported = median(
        cals.iter()
            .map(|c| c.point_error_95.unwrap() * 1e3)
            .collect(),
    );
    let with_rejection = cals.iter().filter(|c| !c.rejected.is_empty()).count();
    println!("10 stations: nls rejected a (good) station in {with_rejection} of {SEEDS} seeds");
    println!(
        "10 stations: nls 95 % point error covers the true error in {covered} of {SEEDS} seeds (median reported {reported:.3} mm)"
    );
    assert!((0.90..=0.98).contains(&rate), "coverage {rate}");
}

#[test]
fn one_mis_paired_station_in_twenty_is_named_and_does_not_move_nls() {
    let protocol = Protocol {
        mis_paired: true,
        ..Protocol::issue(20)
    };
    let (f, cals, cases) = table(&protocol, "20 stations, 1 mis-paired");
    let p = median(f.point_mm);
    assert!(p <= 1.0, "nls median point error {p} mm");
    let named = cals
        .iter()
        .zip(&cases)
        .filter(|(c, k)| c.rejected.contains(&k.bad.unwrap()))
        .count();
    let extra = cals
        .iter()
        .zip(&cases)
        .filter(|(c, k)| c.rejected.iter().any(|i| Some(*i) != k.bad))
        .count();
    println!(
        "20 stations, 1 mis-paired: the bad station named in {named} of {SEEDS} seeds; a good one also rejected in {extra}"
    );
    assert!(named as f64 >= 0.95 * SEEDS as f64, "named in {named}");
}

#[test]
fn parallel_rotation_axes_are_refused_by_every_method() {
    let protocol = Protocol {
        parallel_axes: true,
        ..Protocol::issue(10)
    };
    for seed in 0..SEEDS {
        let case = generate(5000 + seed, &protocol);
        for m in std::iter::once(Method::Nls).chain(Method::CLASSIC) {
            let err = calibrate(
                &case.stations,
                Mode::EyeInHand,
                m,
                &Limits::default(),
                &Options::default(),
            )
            .err()
            .unwrap_or_else(|| panic!("seed {seed}: {} accepted parallel axes", m.name()));
            match &err {
                Error::Degenerate(Degeneracy::ParallelAxes { axis, .. }) => {
                    assert!(axis[2].abs() > 0.999, "axis {axis:?}");
                    assert!(err.to_string().contains("perpendicular"), "{err}");
                }
                other => panic!("seed {seed} {}: {other}", m.name()),
            }
        }
    }
}
