//! Generation tests: capacity, placement rules, leaf cover, determinism, picking, errors.

use super::*;
use crate::world::geometry::Ellipse;

fn leaves_of(world: &World) -> Vec<&Ellipse> {
    world
        .objects()
        .iter()
        .filter_map(|o| match (&o.role, &o.shape) {
            (Role::Leaf, Shape::Ellipse(e)) => Some(e),
            _ => None,
        })
        .collect()
}

/// Share of a target's y-z disc behind which (seen along +x) a leaf lies in front of its centre.
fn disc_cover(world: &World, t: &TargetTruth) -> f64 {
    let leaves: Vec<&Object> = world
        .objects()
        .iter()
        .filter(|o| o.role == Role::Leaf)
        .collect();
    let (mut inside, mut hidden) = (0, 0);
    let n = 40;
    for i in 0..n {
        for j in 0..n {
            let (dy, dz) = (
                (i as f64 + 0.5) / n as f64 * 2.0 - 1.0,
                (j as f64 + 0.5) / n as f64 * 2.0 - 1.0,
            );
            if dy * dy + dz * dz > 1.0 {
                continue;
            }
            inside += 1;
            let o = Point3::new(0.0, t.centre.y + dy * t.radius, t.centre.z + dz * t.radius);
            if leaves.iter().any(|l| {
                l.intersect(linalg::p3(&o), [1.0, 0.0, 0.0], t.centre.x)
                    .is_some()
            }) {
                hidden += 1;
            }
        }
    }
    hidden as f64 / inside as f64
}

#[test]
fn twelve_targets_fit_every_crop_and_seed_and_keep_the_rules() {
    for crop in Crop::ALL {
        let mut leaf_count = 0;
        let mut max_cover: f64 = 0.0;
        for seed in 0..20 {
            let cfg = RowConfig::new(crop, 12, seed);
            let world = World::generate(&cfg).unwrap_or_else(|e| panic!("{crop} seed {seed}: {e}"));
            let ts = world.targets();
            assert_eq!(ts.len(), 12);
            for (k, a) in ts.iter().enumerate() {
                assert_eq!(a.id, k);
                assert!(!a.picked);
                for i in 0..3 {
                    let c = a.centre[i];
                    assert!(
                        c >= cfg.region_min[i] && c <= cfg.region_max[i],
                        "{crop} {seed}: {} outside",
                        a.centre
                    );
                }
                for b in &ts[..k] {
                    let d = b.centre - a.centre;
                    assert!(
                        d.yz().norm() >= a.radius + b.radius + 0.015 - 1e-9,
                        "{crop} {seed}: y-z gap"
                    );
                    assert!(
                        d.norm() >= a.radius + b.radius + 0.020 - 1e-9,
                        "{crop} {seed}: 3D gap"
                    );
                }
                let cover = disc_cover(&world, a);
                max_cover = max_cover.max(cover);
                assert!(
                    cover <= 0.37,
                    "{crop} seed {seed} target {k}: disc {cover:.2} hidden by leaves"
                );
            }
            let leaves = leaves_of(&world);
            leaf_count += leaves.len();
            for leaf in leaves {
                for t in ts {
                    assert!(
                        leaf.distance_to(&t.centre) > t.radius,
                        "{crop} {seed}: a leaf cuts target {}",
                        t.id
                    );
                }
            }
        }
        assert!(
            leaf_count > 20 * 12,
            "{crop}: only {leaf_count} leaves in 20 rows"
        );
        assert!(
            max_cover > 0.1,
            "{crop}: leaves never hide much ({max_cover:.2})"
        );
    }
}

#[test]
fn sugarcane_has_only_target_nodes_yellow() {
    let world = World::generate(&RowConfig::new(Crop::Sugarcane, 12, 3)).unwrap();
    let yellowish = |o: &&Object| o.material.albedo[0] > 0.5 && o.material.albedo[1] > 0.5;
    let yellow: Vec<&Object> = world.objects().iter().filter(yellowish).collect();
    assert_eq!(yellow.len(), 12);
    assert!(yellow.iter().all(|o| o.target_id().is_some()));
    let rings = world
        .objects()
        .iter()
        .filter(|o| matches!(&o.shape, Shape::Cylinder(c) if !c.capped))
        .count();
    assert!(rings > 12, "non-target nodes exist too ({rings} rings)");
}

#[test]
fn generation_is_deterministic_per_seed() {
    for crop in Crop::ALL {
        let a = World::generate(&RowConfig::new(crop, 8, 7)).unwrap();
        let b = World::generate(&RowConfig::new(crop, 8, 7)).unwrap();
        let c = World::generate(&RowConfig::new(crop, 8, 8)).unwrap();
        assert_eq!(a.targets(), b.targets());
        assert_eq!(format!("{:?}", a.objects()), format!("{:?}", b.objects()));
        assert_ne!(a.targets(), c.targets());
    }
}

#[test]
fn pick_removes_the_target_geometry_once() {
    let mut world = World::generate(&RowConfig::new(Crop::Tomato, 5, 1)).unwrap();
    let before = world.objects().len();
    assert!(world.pick(2));
    assert!(world.targets()[2].picked);
    assert!(world.objects().iter().all(|o| o.group() != Some(2)));
    assert_eq!(
        world.objects().len(),
        before - 3,
        "fruit, calyx and peduncle"
    );
    assert!(!world.pick(2), "already picked");
    assert!(!world.pick(99), "unknown");

    let mut cane = World::generate(&RowConfig::new(Crop::Sugarcane, 5, 1)).unwrap();
    let stalk_parts = cane
        .objects()
        .iter()
        .filter(|o| o.role == Role::Scenery)
        .count();
    assert!(cane.pick(0));
    assert!(cane.objects().iter().all(|o| o.target_id() != Some(0)));
    assert_eq!(
        cane.objects()
            .iter()
            .filter(|o| o.role == Role::Scenery)
            .count(),
        stalk_parts,
        "stalk stays"
    );
}

#[test]
fn errors_name_the_offending_value() {
    let e = World::generate(&RowConfig::new(Crop::Goji, 0, 0)).unwrap_err();
    assert!(matches!(e, WorldError::NoTargets) && e.to_string().contains("targets = 0"));

    let mut cfg = RowConfig::new(Crop::Tomato, 4, 0);
    cfg.region_min.y = 0.4;
    let e = World::generate(&cfg).unwrap_err();
    assert!(
        matches!(e, WorldError::BadRegion(_)) && e.to_string().contains("region_min.y = 0.4"),
        "{e}"
    );
    cfg = RowConfig::new(Crop::Tomato, 4, 0);
    cfg.region_max.x = 0.84;
    assert!(
        World::generate(&cfg)
            .unwrap_err()
            .to_string()
            .contains("0.84")
    );

    for crop in Crop::ALL {
        let e = World::generate(&RowConfig::new(crop, 60, 0)).unwrap_err();
        assert!(
            matches!(e, WorldError::TooMany { requested: 60, .. }),
            "{crop}: {e}"
        );
        assert!(e.to_string().contains("60"), "{e}");
    }
}

/// Semi-axes of an ellipsoid shape, from the singular values of its map onto the unit sphere.
fn semi_axes(shape: &Shape) -> Option<Vector3<f64>> {
    match shape {
        Shape::Ellipsoid(e) => Some(e.to_unit().singular_values().map(|s| 1.0 / s)),
        _ => None,
    }
}

#[test]
fn the_shifted_row_draws_shapes_colours_light_and_camera_beyond_the_nominal_one() {
    let (mut eccentric, mut lumpy, mut touching, mut backlit, mut seen) = (0, 0, 0, 0, 0);
    let mut worst_ratio: f64 = 1.0;
    for crop in Crop::ALL {
        for seed in 0..8 {
            let mut cfg = RowConfig::new(crop, 12, seed);
            cfg.domain = Domain::Shifted;
            cfg.light = if seed % 2 == 0 {
                Light::Sun
            } else {
                Light::Shade
            };
            let w = World::generate(&cfg).unwrap_or_else(|e| panic!("{crop} seed {seed}: {e}"));
            assert_eq!(w.targets().len(), 12);
            let again = World::generate(&cfg).unwrap();
            assert_eq!(
                format!("{:?}", w.objects()),
                format!("{:?}", again.objects())
            );
            let nominal = World::generate(&RowConfig {
                domain: Domain::Nominal,
                ..cfg.clone()
            });
            let nominal = nominal.unwrap();
            assert!(nominal.look().is_none() && nominal.sun_travel().is_none());
            assert_ne!(
                format!("{:?}", nominal.objects()),
                format!("{:?}", w.objects())
            );
            let look = w.look().expect("a shifted row sets the camera");
            let exposure = look.gain[1];
            assert!((0.55..=1.8).contains(&exposure), "exposure {exposure}");
            for c in [0, 2] {
                assert!((0.85..=1.15).contains(&(look.gain[c] / exposure)));
            }
            assert!((0.0..=0.3).contains(&look.vignette));
            match (cfg.light, w.sun_travel()) {
                (Light::Shade, s) => assert!(s.is_none()),
                (Light::Sun, Some(t)) => {
                    assert!((t.norm() - 1.0).abs() < 1e-12 && t.z < 0.0);
                    backlit += usize::from(t.x < 0.0);
                }
                (Light::Sun, None) => panic!("no sun"),
            }
            if crop != Crop::Tomato && crop != Crop::Camellia {
                continue;
            }
            for t in w.targets() {
                let own: Vec<&Object> = w
                    .objects()
                    .iter()
                    .filter(|o| o.target_id() == Some(t.id))
                    .collect();
                let body = semi_axes(&own[0].shape).expect("a fruit is an ellipsoid");
                let ratio = body.max() / body.min();
                worst_ratio = worst_ratio.max(ratio);
                eccentric += usize::from(ratio > 1.15);
                lumpy += usize::from(own.len() > 1);
                seen += 1;
                assert!((body.sum() / 3.0 - t.radius).abs() < 1e-12);
            }
            touching += w
                .objects()
                .iter()
                .filter(|o| o.role == Role::Scenery)
                .filter_map(|o| Some((o, semi_axes(&o.shape)?)))
                .filter(|(o, semi)| {
                    let c = Point3::from(o.bound().unwrap().0);
                    w.targets()
                        .iter()
                        .any(|t| (c - t.centre).norm() <= t.radius + semi.sum() / 3.0 + 1e-9)
                })
                .count();
        }
    }
    // Nominal tomatoes stay within 1.05 / 0.95 = 1.105; the shift reaches 1.03 / 0.75 at most.
    assert!(
        worst_ratio > 1.2 && worst_ratio <= 1.03 / 0.75 + 1e-9,
        "{worst_ratio}"
    );
    assert!(eccentric * 3 > seen, "{eccentric} of {seen} eccentric");
    assert!(lumpy * 4 > seen, "{lumpy} of {seen} lumpy");
    assert!(touching > 10, "{touching} touching neighbours");
    assert!(backlit > 0, "no backlight in 16 sunny rows");
}
