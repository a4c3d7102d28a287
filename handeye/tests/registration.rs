//! Point-pair registration: Fitzpatrick's TRE against simulation, and the weighted fit under stereo
//! (depth-dominated) noise.

mod common;

use common::{median, normal3, random_rotation};
use handeye::registration::{Pair, register};
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Ten touched points in a 0.3 x 0.2 x 0.2 m volume 0.4-0.6 m in front of the camera.
fn touched(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|_| {
            Vector3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.1..0.1),
                rng.random_range(0.4..0.6),
            )
        })
        .collect()
}

fn truth(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(0.4, -0.2, 0.6), random_rotation(rng))
}

#[test]
fn ten_pairs_with_1_mm_noise_give_fitzpatricks_tre_at_the_centre() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut tre, mut predicted) = (Vec::new(), Vec::new());
    for _ in 0..2000 {
        let t = truth(&mut rng);
        let pts = touched(&mut rng, 10);
        let pairs: Vec<Pair> = pts
            .iter()
            .map(|c| Pair {
                camera: c + normal3(&mut rng, 1e-3),
                base: (t * Point3::from(*c)).coords,
                camera_cov: None,
            })
            .collect();
        let reg = register(&pairs).unwrap();
        let centre = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        tre.push((reg.transform * Point3::from(centre) - t * Point3::from(centre)).norm() * 1e3);
        predicted.push(reg.predicted_tre(&centre) * 1e3);
    }
    let rms = (tre.iter().map(|e| e * e).sum::<f64>() / tre.len() as f64).sqrt();
    let med = median(tre);
    let pred = median(predicted);
    // Theory at the centroid: the mean of 10 errors of 1 mm per axis, RMS sqrt(3/10) = 0.548 mm, median
    // 1.538 / sqrt(10) = 0.486 mm.
    println!(
        "10 pairs, 1 mm: TRE at the centre median {med:.3} mm, RMS {rms:.3} mm; Fitzpatrick's prediction (median over trials) {pred:.3} mm"
    );
    assert!((med - 0.486).abs() < 0.03, "median {med}");
    assert!((rms - 0.548).abs() < 0.03, "rms {rms}");
    assert!((pred - 0.548).abs() < 0.05, "predicted {pred}");
}

#[test]
fn fitzpatricks_prediction_holds_away_from_the_centre() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let pts = touched(&mut rng, 10);
    let t = truth(&mut rng);
    let far = Vector3::new(0.3, 0.2, 0.8);
    let (mut sq, mut pred) = (0.0, Vec::new());
    let trials = 2000;
    for _ in 0..trials {
        let pairs: Vec<Pair> = pts
            .iter()
            .map(|c| Pair {
                camera: c + normal3(&mut rng, 1e-3),
                base: (t * Point3::from(*c)).coords,
                camera_cov: None,
            })
            .collect();
        let reg = register(&pairs).unwrap();
        sq += (reg.transform * Point3::from(far) - t * Point3::from(far)).norm_squared();
        pred.push(reg.predicted_tre(&far));
    }
    let rms = (sq / trials as f64).sqrt() * 1e3;
    let p = median(pred) * 1e3;
    println!("10 pairs, 1 mm: TRE outside the touched volume RMS {rms:.3} mm, predicted {p:.3} mm");
    assert!((p / rms - 1.0).abs() < 0.1, "{p} vs {rms}");
}

#[test]
fn weighting_by_the_stereo_covariance_beats_kabsch_outside_the_touched_volume() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let cov = Matrix3::from_diagonal(&Vector3::new(
        0.3e-3f64.powi(2),
        0.3e-3f64.powi(2),
        3e-3f64.powi(2),
    ));
    let l = cov.cholesky().unwrap().l();
    let outside = [
        Vector3::new(0.35, 0.25, 0.45),
        Vector3::new(-0.35, 0.25, 0.7),
        Vector3::new(0.35, -0.25, 0.8),
        Vector3::new(-0.35, -0.25, 0.35),
    ];
    let (mut plain, mut weighted, mut predicted, mut sq) =
        (Vec::new(), Vec::new(), Vec::new(), 0.0);
    let trials = 500;
    for _ in 0..trials {
        let t = truth(&mut rng);
        let pts = touched(&mut rng, 10);
        let noisy: Vec<Vector3<f64>> = pts.iter().map(|c| c + l * normal3(&mut rng, 1.0)).collect();
        let pairs = |cov: Option<Matrix3<f64>>| -> Vec<Pair> {
            pts.iter()
                .zip(&noisy)
                .map(|(c, m)| Pair {
                    camera: *m,
                    base: (t * Point3::from(*c)).coords,
                    camera_cov: cov,
                })
                .collect()
        };
        let a = register(&pairs(None)).unwrap();
        let b = register(&pairs(Some(cov))).unwrap();
        assert!(b.weighted && !a.weighted);
        for p in &outside {
            let truth_p = t * Point3::from(*p);
            plain.push((a.transform * Point3::from(*p) - truth_p).norm() * 1e3);
            let e = (b.transform * Point3::from(*p) - truth_p).norm();
            weighted.push(e * 1e3);
            sq += e * e;
            predicted.push(b.predicted_tre(p) * 1e3);
        }
    }
    let (mp, mw) = (median(plain), median(weighted));
    let rms = (sq / (trials * outside.len()) as f64).sqrt() * 1e3;
    let pred = (predicted.iter().map(|e| e * e).sum::<f64>() / predicted.len() as f64).sqrt();
    println!(
        "depth-dominated noise (0.3, 0.3, 3 mm): median TRE outside the touched volume, unweighted {mp:.3} mm, weighted {mw:.3} mm; weighted RMS {rms:.3} mm, predicted {pred:.3} mm"
    );
    assert!(mw < 0.8 * mp, "weighted {mw} vs unweighted {mp}");
    assert!((pred / rms - 1.0).abs() < 0.15, "{pred} vs {rms}");
}

#[test]
fn collinear_or_too_few_points_are_refused() {
    let line: Vec<Pair> = (0..5)
        .map(|k| Pair {
            camera: Vector3::new(0.1 * k as f64, 0.0, 0.5),
            base: Vector3::new(0.1 * k as f64, 0.0, 0.5),
            camera_cov: None,
        })
        .collect();
    assert!(
        register(&line)
            .unwrap_err()
            .to_string()
            .contains("one line")
    );
    assert!(register(&line[..2]).is_err());
}
