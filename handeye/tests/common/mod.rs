//! The synthetic protocol of issue 7: eye-in-hand, a random true X, a 9x6 board of 25 mm squares seen
//! from 0.35-0.6 m, tilted up to 40 degrees and rolled +-90 degrees, with noise on the board pose and
//! the robot pose.
#![allow(dead_code)]

use handeye::{Estimate, Station};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Clone, Copy, Debug)]
pub struct Protocol {
    pub stations: usize,
    /// Per-axis sigma of the target -> camera rotation noise, degrees.
    pub cam_rot_deg: f64,
    /// Per-axis sigma of the target -> camera translation noise, mm.
    pub cam_trans_mm: f64,
    pub robot_rot_deg: f64,
    pub robot_trans_mm: f64,
    /// Replace one station's board pose by that of an unrelated view.
    pub mis_paired: bool,
    /// Every robot rotation about the flange's z axis.
    pub parallel_axes: bool,
    /// Largest tilt of the line of sight from the board normal, degrees.
    pub max_tilt_deg: f64,
    /// Largest roll about the line of sight, degrees.
    pub max_roll_deg: f64,
}

impl Protocol {
    pub fn issue(stations: usize) -> Self {
        Self {
            stations,
            cam_rot_deg: 0.25,
            cam_trans_mm: 1.0,
            robot_rot_deg: 0.005,
            robot_trans_mm: 0.05,
            mis_paired: false,
            parallel_axes: false,
            max_tilt_deg: 40.0,
            max_roll_deg: 90.0,
        }
    }

    pub fn noise_free(stations: usize) -> Self {
        Self {
            cam_rot_deg: 0.0,
            cam_trans_mm: 0.0,
            robot_rot_deg: 0.0,
            robot_trans_mm: 0.0,
            ..Self::issue(stations)
        }
    }
}

pub struct Case {
    pub stations: Vec<Station>,
    pub truth: Estimate,
    /// The mis-paired station.
    pub bad: Option<usize>,
}

pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

pub fn normal3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(normal(rng), normal(rng), normal(rng)) * sigma
}

pub fn random_rotation(rng: &mut ChaCha8Rng) -> UnitQuaternion<f64> {
    let q = nalgebra::Quaternion::new(normal(rng), normal(rng), normal(rng), normal(rng));
    UnitQuaternion::from_quaternion(q)
}

/// A camera pose in the board frame (camera -> target): looking at the board centre from 0.35-0.6 m,
/// its line of sight tilted from the board normal and rolled about itself within the protocol's limits.
fn view(rng: &mut ChaCha8Rng, p: &Protocol) -> Isometry3<f64> {
    let centre = Point3::new(8.0 * 0.025 / 2.0, 5.0 * 0.025 / 2.0, 0.0);
    let tilt = rng.random_range(0.0..p.max_tilt_deg.to_radians());
    let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
    let dist = rng.random_range(0.35..0.6);
    let axis = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
    let dir = Rotation3::new(axis * tilt) * Vector3::new(0.0, 0.0, -1.0);
    let eye = centre + dir * dist;
    let z = -dir;
    let x0 = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = (x0 - z * z.dot(&x0)).normalize();
    let y = z.cross(&x);
    let roll = rng.random_range(-p.max_roll_deg.to_radians()..p.max_roll_deg.to_radians());
    let r = Rotation3::from_basis_unchecked(&[x, y, z]) * Rotation3::new(Vector3::z() * roll);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn noisy(rng: &mut ChaCha8Rng, p: &Isometry3<f64>, rot_deg: f64, trans_mm: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_scaled_axis(normal3(rng, rot_deg.to_radians())) * p.rotation;
    let t = p.translation.vector + normal3(rng, trans_mm * 1e-3);
    Isometry3::from_parts(Translation3::from(t), r)
}

pub fn generate(seed: u64, p: &Protocol) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x = Isometry3::from_parts(
        Translation3::from(Vector3::new(
            rng.random_range(-0.1..0.1),
            rng.random_range(-0.1..0.1),
            rng.random_range(-0.1..0.1),
        )),
        random_rotation(&mut rng),
    );
    // The board lies on a table in front of the robot.
    let w = Isometry3::new(Vector3::new(0.6, -0.1, 0.05), Vector3::new(0.0, 0.0, 0.3));
    let mut views: Vec<Isometry3<f64>> = Vec::new();
    let mut grippers: Vec<Isometry3<f64>> = Vec::new();
    if p.parallel_axes {
        // The flange turns only about its own z axis and translates: every relative axis is z.
        let g0 = w * view(&mut rng, p) * x.inverse();
        for _ in 0..p.stations + 1 {
            let phi = rng.random_range(-1.5..1.5);
            let shift = Vector3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.05..0.05),
            );
            let g = Isometry3::from_parts(
                Translation3::from(g0.translation.vector + shift),
                g0.rotation * UnitQuaternion::from_scaled_axis(Vector3::z() * phi),
            );
            grippers.push(g);
            views.push(x.inverse() * g.inverse() * w);
        }
    } else {
        for _ in 0..p.stations + 1 {
            let c = view(&mut rng, p).inverse(); // target -> camera
            grippers.push(w * c.inverse() * x.inverse());
            views.push(c);
        }
    }
    let bad = p.mis_paired.then(|| rng.random_range(0..p.stations));
    let stations = (0..p.stations)
        .map(|i| {
            let c = if Some(i) == bad {
                views[p.stations]
            } else {
                views[i]
            };
            Station {
                gripper_to_base: noisy(&mut rng, &grippers[i], p.robot_rot_deg, p.robot_trans_mm),
                target_to_camera: noisy(&mut rng, &c, p.cam_rot_deg, p.cam_trans_mm),
            }
        })
        .collect();
    Case {
        stations,
        truth: Estimate { x, w },
        bad,
    }
}

pub fn rotation_error_deg(a: &Estimate, b: &Estimate) -> f64 {
    (a.x.rotation.inverse() * b.x.rotation).angle().to_degrees()
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
