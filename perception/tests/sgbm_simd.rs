//! Every SIMD path of our SGBM gives the same bits: the baseline build and each wider one this CPU
//! has (AVX2, AVX-512) are forced in turn on Middlebury's aloe pair (Debian opencv-doc), in colour
//! at 128 disparities and in grey at 100 (a range that leaves a tail after the 16-lane chunks) with
//! a 7-pixel block, and their fixed-point maps compared value for value: the sweep's own output
//! (before the median and speckle filters, which would hide a pixel that differs alone) and the
//! finished map. A path this CPU lacks is an error when asked for, and named in the output as not
//! compared.

use image::DynamicImage;
use perception::sgbm::cost::MatchPlanes;
use perception::sgbm::sweep::{self, Simd};
use perception::sgbm::{Planes, Sgbm};
use std::path::Path;

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

/// The sweep's fixed-point output over the whole image on one path, as one strip.
fn raw(simd: Simd, params: &Sgbm, left: &Planes, right: &Planes) -> Vec<i16> {
    let cap = params.pre_filter_cap.clamp(15, 63) | 1;
    let lm = MatchPlanes::new(left, cap, 0);
    let rm = MatchPlanes::new(right, cap, params.num_disparities);
    let mut out = vec![-1; left.width() * left.height()];
    sweep::run(simd, params, &lm, &rm, 0, &mut out);
    out
}

/// Where two maps differ.
fn differ(a: &[i16], b: &[i16]) -> usize {
    a.iter().zip(b).filter(|(a, b)| a != b).count()
}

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
        let reference_raw = raw(Simd::Baseline, &params, left, right);
        for simd in [Simd::Avx2, Simd::Avx512] {
            if !simd.supported() {
                // Asked for anyway, it is an error naming the path, not a crash.
                let e = params.compute_on(simd, left, right).unwrap_err();
                assert!(e.to_string().contains(simd.name()), "{e}");
                println!("{}: not on this CPU, not compared", simd.name());
                continue;
            }
            let n = differ(&raw(simd, &params, left, right), &reference_raw);
            assert_eq!(
                n,
                0,
                "{} channel(s), D={nd}: {}'s sweep differs from the baseline's at {n} pixels",
                left.channels(),
                simd.name()
            );
            let map = params.compute_on(simd, left, right).unwrap();
            let n = differ(map.fixed(), reference.fixed());
            assert_eq!(
                n,
                0,
                "{} channel(s), D={nd}: {}'s map differs from the baseline's at {n} pixels",
                left.channels(),
                simd.name()
            );
            compared.push(simd.name());
        }
    }
    println!("compared with the baseline: {compared:?}");
}
