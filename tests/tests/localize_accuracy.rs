//! The first localisation path on the virtual row: every target of every crop found, centres within
//! the harvest's error budget, when seen from the scan pose with the true camera pose.

mod common;

use drivers::camera::StereoCalibration;
use drivers::crop::Crop;
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::{RowConfig, World};
use perception::localize::RectifiedPair;
use perception::{Rectification, RegionStereo, SceneLocalizer};

#[test]
fn every_crop_is_localised_within_the_error_budget() {
    let cal = StereoCalibration::zed2_hd();
    let rect = Rectification::new(&cal);
    let renderer = StereoRenderer::new(cal, RenderOptions::default());
    let camera = common::camera_looking_forward(0.08, 0.0, 0.46);
    for crop in Crop::ALL {
        let world = World::generate(&RowConfig::new(crop, 12, 3)).unwrap();
        let frame = renderer.render(&world, &camera, 1);
        let (l, r) = rect.rectify_pair(&frame.left, &frame.right);
        let found = RegionStereo::default().localize(
            &RectifiedPair {
                rectification: &rect,
                left: &l,
                right: &r,
            },
            crop,
        );
        let mut errors = Vec::new();
        for t in world.targets() {
            let best = found
                .iter()
                .map(|f| ((camera * f.centre) - t.centre).norm())
                .fold(f64::INFINITY, f64::min);
            errors.push(best * 1e3);
        }
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let max = errors.iter().copied().fold(0.0, f64::max);
        eprintln!("{crop}: {} found, errors mm {errors:.2?}", found.len());
        assert!(max < 8.0, "{crop}: max error {max:.2} mm");
        assert!(mean < 3.0, "{crop}: mean error {mean:.2} mm");
        assert!(
            found.len() <= 13,
            "{crop}: {} detections for 12 targets",
            found.len()
        );
    }
}
