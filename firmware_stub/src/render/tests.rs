//! Renderer tests: projection geometry, determinism, picking, visibility of every target, speed.

use super::*;
use crate::world::{Light, RowConfig, TargetTruth};
use drivers::camera::Intrinsics;
use drivers::crop::Crop;
use nalgebra::{Point3, Rotation3, Translation3, Vector3};
use std::time::Instant;

/// The standard camera pose: at (0.05, 0, 0.46), optical axis along base +x, image x along base -y,
/// image y along base -z.
fn standard_pose() -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        -Vector3::y(),
        -Vector3::z(),
        Vector3::x(),
    ]));
    Isometry3::from_parts(
        Translation3::new(0.05, 0.0, 0.46),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The default rig at 1/`k` of its resolution (same field of view), for tests that need less detail.
fn scaled_rig(k: u32) -> StereoCalibration {
    let f = k as f64;
    let scale = |c: Intrinsics| Intrinsics {
        width: c.width / k,
        height: c.height / k,
        fx: c.fx / f,
        fy: c.fy / f,
        cx: (c.cx + 0.5) / f - 0.5,
        cy: (c.cy + 0.5) / f - 0.5,
        ..c
    };
    let rig = StereoCalibration::zed2_hd();
    StereoCalibration {
        left: scale(rig.left),
        right: scale(rig.right),
        ..rig
    }
}

fn ids_only() -> RenderOptions {
    RenderOptions {
        supersample: 1,
        ..RenderOptions::default()
    }
}

/// Mean pixel position and count of id `id` (1-based) in a map.
fn centroid(ids: &IdMap, id: u32) -> (f64, f64, usize) {
    let (mut su, mut sv, mut n) = (0.0, 0.0, 0);
    for v in 0..ids.height {
        for u in 0..ids.width {
            if ids.get(u, v) == id {
                su += u as f64;
                sv += v as f64;
                n += 1;
            }
        }
    }
    (su / n as f64, sv / n as f64, n)
}

fn pixel_counts(ids: &IdMap, targets: usize) -> Vec<usize> {
    let mut counts = vec![0; targets + 1];
    for &k in &ids.ids {
        counts[k as usize] += 1;
    }
    counts
}

#[test]
fn sphere_centroid_matches_the_projection_of_its_centre_in_both_cameras() {
    let rig = StereoCalibration::zed2_hd();
    let renderer = StereoRenderer::new(rig.clone(), ids_only());
    let pose = standard_pose();
    let centres = [
        Point3::new(0.55, 0.0, 0.46),
        Point3::new(0.50, 0.20, 0.56),
        Point3::new(0.60, -0.22, 0.34),
        Point3::new(0.45, 0.12, 0.31),
        Point3::new(0.62, 0.05, 0.62),
    ];
    for centre in centres {
        let world = World::single_sphere(centre, 0.005);
        let (left_ids, right_ids) = renderer.render_ids(&world, &pose);
        let in_left = pose.inverse_transform_point(&centre);
        let in_right = rig.left_to_right(&in_left);
        for (ids, cam, p, side) in [
            (&left_ids, &rig.left, in_left, "left"),
            (&right_ids, &rig.right, in_right, "right"),
        ] {
            let expected = cam.project(&p).unwrap();
            let (u, v, n) = centroid(ids, 1);
            assert!(n > 80, "{side} {centre}: only {n} pixels");
            let err = (u - expected.x).hypot(v - expected.y);
            assert!(
                err < 0.2,
                "{side} {centre}: centroid ({u:.3}, {v:.3}) vs projection {expected} ({err:.3} px)"
            );
        }
    }
}

#[test]
fn same_seeds_give_identical_images_and_frame_seeds_change_the_noise() {
    let world = World::generate(&RowConfig::new(Crop::Tomato, 6, 4)).unwrap();
    let opts = RenderOptions::default();
    let a = StereoRenderer::new(scaled_rig(4), opts).render(&world, &standard_pose(), 9);
    let b = StereoRenderer::new(scaled_rig(4), opts).render(&world, &standard_pose(), 9);
    assert!(
        a.left == b.left
            && a.right == b.right
            && a.left_ids == b.left_ids
            && a.right_ids == b.right_ids
    );
    let c = StereoRenderer::new(scaled_rig(4), opts).render(&world, &standard_pose(), 10);
    let changed = a
        .left
        .as_raw()
        .iter()
        .zip(c.left.as_raw())
        .filter(|(x, y)| x != y)
        .count();
    assert!(
        changed > a.left.as_raw().len() / 3,
        "only {changed} values changed"
    );
    assert_eq!(a.left_ids, c.left_ids, "noise does not move geometry");
    let noiseless = RenderOptions {
        noise_sigma: 0.0,
        ..opts
    };
    let quiet = StereoRenderer::new(scaled_rig(4), noiseless);
    assert_eq!(
        quiet.render(&world, &standard_pose(), 1).left,
        quiet.render(&world, &standard_pose(), 2).left
    );
}

#[test]
fn targets_look_like_their_crop_and_shade_is_dimmer() {
    let renderer = StereoRenderer::new(scaled_rig(4), RenderOptions::default());
    let mean_of = |img: &RgbImage, ids: &IdMap, pred: &dyn Fn(u32) -> bool| {
        let mut sum = Vector3::zeros();
        let mut n = 0.0;
        for (p, &k) in img.pixels().zip(&ids.ids) {
            if pred(k) {
                sum += Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                n += 1.0;
            }
        }
        sum / n
    };
    let mut cfg = RowConfig::new(Crop::Tomato, 12, 2);
    let sun = renderer.render(&World::generate(&cfg).unwrap(), &standard_pose(), 0);
    let red = mean_of(&sun.left, &sun.left_ids, &|k| k > 0);
    assert!(
        red.x > 2.0 * red.y && red.x > 2.0 * red.z,
        "tomatoes not red: {red}"
    );
    cfg.light = Light::Shade;
    let shade = renderer.render(&World::generate(&cfg).unwrap(), &standard_pose(), 0);
    let (b_sun, b_shade) = (
        mean_of(&sun.left, &sun.left_ids, &|_| true),
        mean_of(&shade.left, &shade.left_ids, &|_| true),
    );
    assert!(
        b_shade.sum() < 0.9 * b_sun.sum(),
        "shade {b_shade} vs sun {b_sun}"
    );
    cfg = RowConfig::new(Crop::Sugarcane, 12, 2);
    let cane = renderer.render(&World::generate(&cfg).unwrap(), &standard_pose(), 0);
    let node = mean_of(&cane.left, &cane.left_ids, &|k| k > 0);
    let rest = mean_of(&cane.left, &cane.left_ids, &|k| k == 0);
    assert!(
        node.y > 1.3 * rest.y && node.x > node.z * 1.5,
        "nodes not yellow: {node} vs {rest}"
    );
}

#[test]
fn a_picked_target_leaves_the_id_maps() {
    let renderer = StereoRenderer::new(StereoCalibration::zed2_hd(), ids_only());
    for crop in [Crop::Tomato, Crop::Goji, Crop::Sugarcane] {
        let mut world = World::generate(&RowConfig::new(crop, 12, 5)).unwrap();
        let (before, _) = renderer.render_ids(&world, &standard_pose());
        let counts = pixel_counts(&before, 12);
        assert!(counts[4] > 50, "{crop}: target 3 shows {} px", counts[4]);
        assert!(world.pick(3));
        let (after, right) = renderer.render_ids(&world, &standard_pose());
        let counts_after = pixel_counts(&after, 12);
        assert_eq!(counts_after[4], 0, "{crop}: picked target still rendered");
        assert_eq!(pixel_counts(&right, 12)[4], 0);
        assert!(
            counts_after
                .iter()
                .enumerate()
                .all(|(k, &c)| k == 4 || k == 0 || c >= counts[k]),
            "others keep showing"
        );
    }
}

/// Pixels of each target, with leaves and without.
fn visibility(
    renderer: &StereoRenderer,
    world: &World,
    targets: &[TargetTruth],
) -> Vec<(f64, f64)> {
    let pose = standard_pose();
    let (l, r) = renderer.render_ids(world, &pose);
    let (l0, r0) = renderer.render_ids(&world.without_leaves(), &pose);
    let (cl, cr) = (
        pixel_counts(&l, targets.len()),
        pixel_counts(&r, targets.len()),
    );
    let (cl0, cr0) = (
        pixel_counts(&l0, targets.len()),
        pixel_counts(&r0, targets.len()),
    );
    targets
        .iter()
        .map(|t| {
            let k = t.id + 1;
            assert!(
                cl0[k] > 30 && cr0[k] > 30,
                "target {} hardly in view ({} / {} px)",
                t.id,
                cl0[k],
                cr0[k]
            );
            (cl[k] as f64 / cl0[k] as f64, cr[k] as f64 / cr0[k] as f64)
        })
        .collect()
}

#[test]
fn every_target_is_at_least_forty_percent_visible_in_both_cameras() {
    // Half resolution: still hundreds of pixels per target, at a quarter of the cost.
    let renderer = StereoRenderer::new(scaled_rig(2), ids_only());
    for crop in Crop::ALL {
        let mut least: f64 = 1.0;
        for seed in [0, 1, 2] {
            let world = World::generate(&RowConfig::new(crop, 12, seed)).unwrap();
            for (k, (l, r)) in visibility(&renderer, &world, world.targets())
                .into_iter()
                .enumerate()
            {
                assert!(
                    l >= 0.4 && r >= 0.4,
                    "{crop} seed {seed} target {k}: visible {l:.2} left, {r:.2} right"
                );
                least = least.min(l).min(r);
            }
        }
        println!("{crop}: least visible share {least:.2}");
        assert!(least < 0.95, "{crop}: leaves never hide anything");
    }
}

/// CPU seconds this process has used (user + system), from /proc: wall time alone misleads on a
/// shared machine.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// Run with `cargo test -p firmware_stub --release -- --ignored --nocapture render_speed`.
#[test]
#[ignore = "timing, release only"]
fn render_speed_of_a_full_stereo_pair() {
    let world = World::generate(&RowConfig::new(Crop::Tomato, 12, 0)).unwrap();
    let t0 = Instant::now();
    let renderer = StereoRenderer::new(StereoCalibration::zed2_hd(), RenderOptions::default());
    println!("ray tables: {:.3} s", t0.elapsed().as_secs_f64());
    for frame in 0..3 {
        let (t, cpu) = (Instant::now(), cpu_seconds());
        let out = renderer.render(&world, &standard_pose(), frame);
        println!(
            "1280x720 pair, 2x2, sun: {:.3} s wall, {:.2} s CPU on {} threads",
            t.elapsed().as_secs_f64(),
            cpu_seconds() - cpu,
            rayon::current_num_threads()
        );
        if frame == 0 && std::env::var_os("RENDER_DUMP").is_some() {
            out.left.save("/tmp/render_left.png").unwrap();
            out.right.save("/tmp/render_right.png").unwrap();
        }
    }
}

/// FNV-1a, 64 bit: a stable digest of bytes (std's hasher may change between releases).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Digests of the nominal row and of its render (quarter resolution, both cameras, images and id
/// maps), per crop, as the code before the shifted domain made them: the nominal domain is that row
/// bit for bit.
#[test]
fn the_nominal_row_and_its_render_are_those_of_before_the_shifted_domain() {
    let renderer = StereoRenderer::new(scaled_rig(4), RenderOptions::default());
    let mut digests = Vec::new();
    for crop in Crop::ALL {
        let world = World::generate(&RowConfig::new(crop, 12, 3)).unwrap();
        let placed = format!("{:?} {:?}", world.targets(), world.objects());
        let r = renderer.render(&world, &standard_pose(), 3);
        let ids: Vec<u8> = r
            .left_ids
            .ids
            .iter()
            .chain(&r.right_ids.ids)
            .flat_map(|k| k.to_le_bytes())
            .collect();
        let image = [r.left.as_raw().as_slice(), r.right.as_raw(), &ids].concat();
        digests.push((fnv1a(placed.as_bytes()), fnv1a(&image)));
    }
    println!("{digests:#x?}");
    assert_eq!(digests, GOLDEN);
}

/// Printed by the test above on commit 59bd2af, before the shifted domain existed.
const GOLDEN: [(u64, u64); 4] = [
    (0x421e_5936_18ba_24ef, 0x1c63_e8c3_c869_2c1b),
    (0x8849_fd63_f2a2_a786, 0x76b3_1d2a_4f9c_755b),
    (0x2590_b18e_1e7d_0d4d, 0x8210_63d7_d10b_15c3),
    (0xf561_9852_d68e_295b, 0x01f7_68d8_fe7d_6f02),
];

#[test]
fn every_shifted_target_is_at_least_forty_percent_visible_and_the_camera_changes_the_image() {
    let renderer = StereoRenderer::new(scaled_rig(2), ids_only());
    for crop in Crop::ALL {
        for seed in [0, 1] {
            let mut cfg = RowConfig::new(crop, 12, seed);
            cfg.domain = crate::world::Domain::Shifted;
            let world = World::generate(&cfg).unwrap();
            for (k, (l, r)) in visibility(&renderer, &world, world.targets())
                .into_iter()
                .enumerate()
            {
                assert!(
                    l >= 0.4 && r >= 0.4,
                    "{crop} seed {seed} target {k}: visible {l:.2} left, {r:.2} right"
                );
            }
        }
    }
    // The same shifted row with and without a camera response: exposure, white balance and
    // vignetting move the pixel values, never the geometry.
    let mut cfg = RowConfig::new(Crop::Tomato, 8, 3);
    cfg.domain = crate::world::Domain::Shifted;
    let plain = World::generate(&cfg).unwrap().with_look(None);
    let world = plain.clone().with_look(Some(crate::world::Look {
        gain: [1.5, 1.6, 1.7],
        vignette: 0.3,
    }));
    let renderer = StereoRenderer::new(scaled_rig(4), RenderOptions::default());
    let (a, b) = (
        renderer.render(&world, &standard_pose(), 1),
        renderer.render(&plain, &standard_pose(), 1),
    );
    assert_eq!(a.left_ids, b.left_ids);
    let changed = a
        .left
        .as_raw()
        .iter()
        .zip(b.left.as_raw())
        .filter(|(x, y)| x.abs_diff(**y) > 8)
        .count();
    assert!(
        changed > a.left.as_raw().len() / 4,
        "{changed} values changed"
    );
}
