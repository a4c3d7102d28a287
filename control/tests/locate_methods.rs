//! The detection-driven localisation methods on one render of each crop, with boxes from ground truth.
//!
//! Bounds are what each method is for (measured with `harvester bench localize`; the closing notes
//! hold the 40-scene figures): `region-fit` on every crop, the papers' box-centre matchers on the
//! crops they were made for (census: tomato, paper 001; lbp-ncc: Camellia, paper 004) and on the
//! sugarcane node; and every method's result for a box is a target or a typed refusal, never a panic.

use control::bench_localize::{BenchLocalizeArgs, bench_crop};
use drivers::crop::Crop;
use perception::locate;

fn bench(crop: Crop) -> std::collections::BTreeMap<String, control::bench_localize::MethodReport> {
    let args = BenchLocalizeArgs {
        crop: None,
        scenes: 2,
        seed: 5,
        box_noise: 1.0,
        methods: None,
        stereo_model: None,
        domain: firmware_stub::world::Domain::Nominal,
        repeat: 1,
        json: false,
    };
    let methods: Vec<_> = locate::METHODS
        .iter()
        .map(|m| locate::method(m).unwrap())
        .collect();
    bench_crop(crop, &args, &methods).unwrap()
}

fn median(r: &control::bench_localize::MethodReport) -> f64 {
    r.median_mm.expect("some targets located")
}

#[test]
fn each_method_meets_its_bounds_on_the_crop_it_was_made_for() {
    for crop in Crop::ALL {
        let report = bench(crop);
        for (name, r) in &report {
            eprintln!(
                "{crop} {name}: {} targets, {} failed, mean {:?} median {:?} p95 {:?} max {:?} \
                 2sig {:?}",
                r.targets, r.failures, r.mean_mm, r.median_mm, r.p95_mm, r.max_mm, r.within_2_sigma
            );
            assert!(r.targets >= 12, "{crop}: only {} targets scored", r.targets);
        }
        let region = &report["region-fit"];
        assert!(
            median(region) < 2.0,
            "{crop} region-fit median {:.2}",
            median(region)
        );
        assert!(region.p95_mm.unwrap() < 5.0, "{crop} region-fit p95");
        assert!(region.failures <= 1, "{crop} region-fit failures");
        assert!(report["dense"].failures <= 2, "{crop} dense failures");
        let (census, lbp) = (&report["census"], &report["lbp-ncc"]);
        match crop {
            Crop::Camellia => {
                assert!(median(region) < 1.0);
                assert!(median(&report["dense"]) < 3.0);
                assert!(median(lbp) < 3.0, "camellia lbp-ncc {:.2}", median(lbp));
                assert!(
                    median(census) < 3.0,
                    "camellia census {:.2}",
                    median(census)
                );
            }
            Crop::Tomato => {
                assert!(median(census) < 4.0, "tomato census {:.2}", median(census));
                assert!(median(&report["dense"]) < 4.0);
                // The point-cloud fit on SGBM points is biased by millimetres (see the module doc of
                // perception::locate::sphere); this bounds it until a learned stereo model feeds it.
                assert!(median(&report["sphere-fit"]) < 10.0);
            }
            Crop::Sugarcane => {
                assert!(median(&report["dense"]) < 3.0);
                assert!(median(lbp) < 4.0, "sugarcane lbp-ncc {:.2}", median(lbp));
                assert!(
                    median(census) < 4.0,
                    "sugarcane census {:.2}",
                    median(census)
                );
            }
            // Box-centre matchers are not for berry clusters (the goji paper uses dense disparity).
            Crop::Goji => {}
        }
    }
}
