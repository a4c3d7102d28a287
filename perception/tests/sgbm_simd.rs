//! Every SIMD path of our SGBM gives the same bits: the baseline build and each wider one this CPU
//! has (AVX2, AVX-512) are forced in turn on Middlebury's aloe pair (Debian opencv-doc), in colour
//! at 128 disparities and in grey at 100 (a range that leaves a tail after the 16-lane chunks) with
//! a 7-pixel block, and their fixed-point maps compared value for value. A path this CPU lacks is
//! an error when asked for, and named in the output as not compared.

use image::DynamicImage;
use perception::sgbm::sweep::Simd;
use perception::sgbm::{Planes, Sgbm};
use std::path::Path;

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

fn open(name: &str) -> DynamicImage {
    let path = Path::new(SAMPLES).join(name);
    image::open(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e}; install opencv-doc (scripts/deps.d/calib.sh)",
            path.display()
        )
    })
}

#[test]
fn every_simd_path_gives_the_same_bits() {
    let (l, r) = (open("aloeL.jpg"), open("aloeR.jpg"));
    let colour = (
        Planes::from_rgb(&l.to_rgb8()),
        Planes::from_rgb(&r.to_rgb8()),
    );
    let grey = (
        Planes::from_gray(&l.to_luma8()),
        Planes::from_gray(&r.to_luma8()),
    );
    let mut compared = Vec::new();
    for ((left, right), nd, block) in [(&colour, 128, 5), (&grey, 100, 7)] {
        let params = Sgbm::new(nd, block, left.channels());
        let reference = params.compute_on(Simd::Baseline, left, right).unwrap();
        assert!(reference.valid_fraction() > 0.5, "a map worth comparing");
        for simd in [Simd::Avx2, Simd::Avx512] {
            if !simd.supported() {
                // Asked for anyway, it is an error naming the path, not a crash.
                let e = params.compute_on(simd, left, right).unwrap_err();
                assert!(e.to_string().contains(simd.name()), "{e}");
                println!("{}: not on this CPU, not compared", simd.name());
                continue;
            }
            let map = params.compute_on(simd, left, right).unwrap();
            let differ = map
                .fixed()
                .iter()
                .zip(reference.fixed())
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(
                differ,
                0,
                "{} channel(s), D={nd}: {} differs from the baseline at {differ} pixels",
                left.channels(),
                simd.name()
            );
            compared.push(simd.name());
        }
    }
    println!("compared with the baseline: {compared:?}");
}
