//! Matching the box's descriptors with the band's: nearest neighbour under Lowe's distance-ratio test
//! (2004, Sec. 7.1), then the rectified pair's epipolar constraint (paper 000, Sec. 3.3.1): a match
//! must lie on the same row, within a few pixels, and at a disparity the depth range allows.

use super::descriptor::Descriptor;

/// A keypoint's image position (full rectified image, pixels) and descriptor.
#[derive(Clone, Copy, Debug)]
pub struct Feature {
    pub x: f64,
    pub y: f64,
    pub descriptor: Descriptor,
}

/// A left-right correspondence, full-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub left: (f64, f64),
    pub right: (f64, f64),
}

/// Parameters of the matcher.
#[derive(Clone, Copy, Debug)]
pub struct MatchParams {
    /// Largest ratio of the nearest to the second-nearest descriptor distance.
    pub ratio: f32,
    /// Largest row difference of a match, pixels.
    pub max_dy: f64,
    /// Disparity range, pixels.
    pub d_min: f64,
    pub d_max: f64,
}

/// Squared distance, summed in eight lanes (so that it vectorises) and then across them.
fn dist2(a: &Descriptor, b: &Descriptor) -> f32 {
    let mut acc = [0f32; 8];
    for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        for l in 0..8 {
            let d = x[l] - y[l];
            acc[l] += d * d;
        }
    }
    acc.iter().sum()
}

/// The matches of `left` among `right` that pass the ratio test and the epipolar constraint.
pub fn match_features(left: &[Feature], right: &[Feature], p: &MatchParams) -> Vec<Correspondence> {
    left.iter()
        .filter_map(|l| {
            let (mut best, mut second, mut at) = (f32::INFINITY, f32::INFINITY, None);
            for (j, r) in right.iter().enumerate() {
                let d = dist2(&l.descriptor, &r.descriptor);
                if d < best {
                    (second, best, at) = (best, d, Some(j));
                } else if d < second {
                    second = d;
                }
            }
            let r = &right[at?];
            let disparity = l.x - r.x;
            (best < p.ratio * p.ratio * second
                && (l.y - r.y).abs() <= p.max_dy
                && disparity >= p.d_min
                && disparity <= p.d_max)
                .then_some(Correspondence {
                    left: (l.x, l.y),
                    right: (r.x, r.y),
                })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feature(x: f64, y: f64, bin: usize, noise: f32) -> Feature {
        let mut descriptor = [0.0; 128];
        descriptor[bin] = 1.0;
        descriptor[(bin + 1) % 128] = noise;
        Feature { x, y, descriptor }
    }

    #[test]
    fn ratio_and_epipolar_constraints_reject_what_they_should() {
        let p = MatchParams {
            ratio: 0.8,
            max_dy: 2.0,
            d_min: 10.0,
            d_max: 100.0,
        };
        let left = [
            feature(200.0, 50.0, 0, 0.0),  // unique, same row: kept
            feature(210.0, 60.0, 5, 0.0),  // its twin is 6 rows off: dropped
            feature(220.0, 70.0, 9, 0.0),  // two equally near candidates: dropped by the ratio
            feature(230.0, 80.0, 20, 0.0), // nearest at a negative disparity: dropped
        ];
        let right = [
            feature(160.0, 50.5, 0, 0.05),
            feature(170.0, 66.0, 5, 0.0),
            feature(180.0, 70.0, 9, 0.1),
            feature(150.0, 70.0, 9, 0.1),
            feature(240.0, 80.0, 20, 0.0),
        ];
        let m = match_features(&left, &right, &p);
        assert_eq!(
            m,
            vec![Correspondence {
                left: (200.0, 50.0),
                right: (160.0, 50.5)
            }]
        );
    }
}
