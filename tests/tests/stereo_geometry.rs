//! The renderer, the rectification and the matcher agree on geometry: a flat textured plane at a known
//! depth gives disparity f B / Z.

mod common;

use drivers::camera::StereoCalibration;
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::World;
use nalgebra::{Point3, Vector3};
use perception::Rectification;
use perception::zncc::{Gray, MatchParams, match_pixel};

#[test]
fn a_fronto_parallel_plane_gives_disparity_f_b_over_z() {
    let cal = StereoCalibration::zed2_hd();
    let rect = Rectification::new(&cal);
    let renderer = StereoRenderer::new(cal.clone(), RenderOptions::default());
    let camera = common::camera_looking_forward(0.0, 0.0, 0.5);
    for depth in [0.45, 0.7] {
        let world = World::flat_plane(depth);
        let frame = renderer.render(&world, &camera, 1);
        let (l, r) = rect.rectify_pair(&frame.left, &frame.right);
        let (gl, gr) = (Gray::from_rgb(&l), Gray::from_rgb(&r));
        let mut errors = Vec::new();
        for v in (100..620).step_by(40) {
            for u in (300..1000).step_by(40) {
                let Some(m) = match_pixel(&gl, &gr, u, v, 40, 260, &MatchParams::default()) else {
                    continue;
                };
                // Where the rectified left ray through (u, v) meets the plane x = depth (base frame).
                let ray_rect = Vector3::new(
                    (u as f64 - rect.cx) / rect.f,
                    (v as f64 - rect.cy) / rect.f,
                    1.0,
                );
                let ray_cam = rect.r1.inverse() * ray_rect;
                let ray_base = camera.rotation * ray_cam;
                let t = (depth - camera.translation.x) / ray_base.x;
                let p_cam = Point3::from(ray_cam * t);
                let z_rect = (rect.r1 * p_cam).z;
                let expected = rect.f * rect.baseline / z_rect;
                errors.push(m.disparity - expected);
            }
        }
        assert!(
            errors.len() > 150,
            "only {} matches at {depth} m",
            errors.len()
        );
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
        abs.sort_by(f64::total_cmp);
        let median = abs[abs.len() / 2];
        assert!(mean.abs() < 0.05, "bias {mean:.3} px at {depth} m");
        assert!(median < 0.15, "median |error| {median:.3} px at {depth} m");
    }
}
