//! The homography between the box's and the band's matched keypoints (paper 000, Sec. 3.3.2, Eq. 4-5):
//! the direct linear transform on Hartley-normalised points (Hartley and Zisserman 2004, Alg. 4.2) in a
//! seeded RANSAC over minimal 4-point samples (Fischler and Bolles 1981), refitted on the inliers and
//! polished by Gauss-Newton on the transfer error. The paper's H maps right to left; ours maps left to
//! right (its inverse), so the box centre goes through it directly. The inlier residuals give the
//! covariance of H, and with it the uncertainty of the mapped box centre.

use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};

use super::matching::Correspondence;

/// Parameters of the robust fit.
#[derive(Clone, Copy, Debug)]
pub struct RansacParams {
    /// Largest transfer error of an inlier, pixels.
    pub threshold: f64,
    pub max_iterations: usize,
    /// Probability of drawing one all-inlier sample that ends the search early.
    pub confidence: f64,
    pub seed: u64,
}

/// A point pair, left then right.
type Pair = ((f64, f64), (f64, f64));

/// SplitMix64: a small seeded generator, so that a fit is reproducible.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// A similarity moving points to their centroid at mean distance sqrt 2: (scale, cx, cy).
fn normaliser(pts: &[(f64, f64)]) -> (f64, f64, f64) {
    let n = pts.len() as f64;
    let (cx, cy) = pts
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let mean = pts
        .iter()
        .map(|p| ((p.0 - cx).powi(2) + (p.1 - cy).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    (std::f64::consts::SQRT_2 / mean.max(1e-9), cx, cy)
}

fn apply(h: &Matrix3<f64>, p: (f64, f64)) -> (f64, f64) {
    let v = h * Vector3::new(p.0, p.1, 1.0);
    (v.x / v.z, v.y / v.z)
}

/// DLT: the H (up to scale) minimising the algebraic error over point pairs, already normalised.
fn dlt(pairs: &[Pair]) -> Option<Matrix3<f64>> {
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for &((x, y), (u, v)) in pairs {
        let r1 = SVector::<f64, 9>::from([-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
        let r2 = SVector::<f64, 9>::from([0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = SymmetricEigen::new(ata);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = eig.eigenvectors.column(k);
    let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    (m[(2, 2)].abs() > 1e-12).then(|| m / m[(2, 2)])
}

/// d(u, v) / d(h0..h7) of the point `p` mapped by `h` (h22 = 1).
fn jacobian(h: &Matrix3<f64>, p: (f64, f64)) -> ([f64; 8], [f64; 8]) {
    let (x, y) = p;
    let w = h[(2, 0)] * x + h[(2, 1)] * y + 1.0;
    let u = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w;
    let v = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w;
    (
        [x / w, y / w, 1.0 / w, 0.0, 0.0, 0.0, -u * x / w, -u * y / w],
        [0.0, 0.0, 0.0, x / w, y / w, 1.0 / w, -v * x / w, -v * y / w],
    )
}

fn params(h: &Matrix3<f64>) -> [f64; 8] {
    [
        h[(0, 0)],
        h[(0, 1)],
        h[(0, 2)],
        h[(1, 0)],
        h[(1, 1)],
        h[(1, 2)],
        h[(2, 0)],
        h[(2, 1)],
    ]
}

fn from_params(p: &[f64]) -> Matrix3<f64> {
    Matrix3::new(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], 1.0)
}

/// A fitted homography, left image to right image, with the covariance of its parameters.
#[derive(Clone, Debug)]
pub struct HomographyFit {
    /// H in normalised coordinates, and the two normalisers (scale, cx, cy).
    hn: Matrix3<f64>,
    left_norm: (f64, f64, f64),
    right_norm: (f64, f64, f64),
    /// Covariance of hn's eight free parameters.
    cov: SMatrix<f64, 8, 8>,
    /// Indices of the inlier correspondences.
    pub inliers: Vec<usize>,
}

impl HomographyFit {
    fn to_left_norm(&self, p: (f64, f64)) -> (f64, f64) {
        let (s, cx, cy) = self.left_norm;
        (s * (p.0 - cx), s * (p.1 - cy))
    }

    /// The right-image point of left-image point `p`, pixels.
    pub fn map(&self, p: (f64, f64)) -> (f64, f64) {
        let (u, v) = apply(&self.hn, self.to_left_norm(p));
        let (s, cx, cy) = self.right_norm;
        (u / s + cx, v / s + cy)
    }

    /// Standard deviation of the mapped x of `p` from the uncertainty of H, pixels.
    pub fn map_sigma_x(&self, p: (f64, f64)) -> f64 {
        let (gu, _) = jacobian(&self.hn, self.to_left_norm(p));
        let g = SVector::<f64, 8>::from(gu);
        (g.transpose() * self.cov * g)[(0, 0)].max(0.0).sqrt() / self.right_norm.0
    }
}

/// Robust homography of `matches`; None with fewer than `min_inliers` (at least 5, so that the
/// residuals have a degree of freedom left) consistent matches.
pub fn fit_homography(
    matches: &[Correspondence],
    p: &RansacParams,
    min_inliers: usize,
) -> Option<HomographyFit> {
    let n = matches.len();
    let min_inliers = min_inliers.max(5);
    if n < min_inliers {
        return None;
    }
    let left: Vec<(f64, f64)> = matches.iter().map(|m| m.left).collect();
    let right: Vec<(f64, f64)> = matches.iter().map(|m| m.right).collect();
    let (ln, rn) = (normaliser(&left), normaliser(&right));
    let norm = |q: (f64, f64, f64), x: (f64, f64)| (q.0 * (x.0 - q.1), q.0 * (x.1 - q.2));
    let pairs: Vec<Pair> = left
        .iter()
        .zip(&right)
        .map(|(l, r)| (norm(ln, *l), norm(rn, *r)))
        .collect();
    // Inlier test in pixels of the right image.
    let thr2 = (p.threshold * rn.0).powi(2);
    let residuals = |h: &Matrix3<f64>| -> Vec<f64> {
        pairs
            .iter()
            .map(|(l, r)| {
                let (u, v) = apply(h, *l);
                (u - r.0).powi(2) + (v - r.1).powi(2)
            })
            .collect()
    };
    let inliers_of = |h: &Matrix3<f64>| -> (Vec<usize>, f64) {
        let res = residuals(h);
        let idx: Vec<usize> = (0..n).filter(|&i| res[i] < thr2).collect();
        let cost = res.iter().map(|r| r.min(thr2)).sum();
        (idx, cost)
    };
    let collinear = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| {
        ((b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)).abs() < 1e-3
    };
    let mut rng = SplitMix(p.seed);
    let mut best: Option<(Vec<usize>, f64)> = None;
    let mut needed = p.max_iterations;
    let mut it = 0;
    while it < needed.min(p.max_iterations) {
        it += 1;
        let mut s = [0usize; 4];
        for k in 0..4 {
            s[k] = loop {
                let c = rng.below(n);
                if !s[..k].contains(&c) {
                    break c;
                }
            };
        }
        let q: Vec<_> = s.iter().map(|&i| pairs[i]).collect();
        let pts = |f: fn(&Pair) -> (f64, f64)| -> Vec<(f64, f64)> { q.iter().map(f).collect() };
        let degenerate = [pts(|p| p.0), pts(|p| p.1)].iter().any(|v| {
            collinear(v[0], v[1], v[2])
                || collinear(v[0], v[1], v[3])
                || collinear(v[0], v[2], v[3])
                || collinear(v[1], v[2], v[3])
        });
        if degenerate {
            continue;
        }
        let Some(h) = dlt(&q) else { continue };
        let (idx, cost) = inliers_of(&h);
        let better = match &best {
            None => true,
            Some((b, c)) => idx.len() > b.len() || (idx.len() == b.len() && cost < *c),
        };
        if better {
            let w = idx.len() as f64 / n as f64;
            let miss = 1.0 - w.powi(4);
            if miss <= 1e-12 {
                needed = it;
            } else {
                needed = ((1.0 - p.confidence).ln() / miss.ln()).ceil() as usize;
            }
            best = Some((idx, cost));
        }
    }
    let (mut idx, _) = best?;
    // Refit on the inliers, twice (the inlier set may grow), then Gauss-Newton on transfer error.
    let mut h = Matrix3::identity();
    for _ in 0..2 {
        if idx.len() < min_inliers {
            return None;
        }
        let q: Vec<_> = idx.iter().map(|&i| pairs[i]).collect();
        h = dlt(&q)?;
        idx = inliers_of(&h).0;
    }
    if idx.len() < min_inliers {
        return None;
    }
    let m = idx.len();
    let mut jtj = SMatrix::<f64, 8, 8>::zeros();
    let mut rss = 0.0;
    for _ in 0..5 {
        let mut j = DMatrix::<f64>::zeros(2 * m, 8);
        let mut r = DVector::<f64>::zeros(2 * m);
        for (row, &i) in idx.iter().enumerate() {
            let (l, t) = pairs[i];
            let (ju, jv) = jacobian(&h, l);
            let (u, v) = apply(&h, l);
            for c in 0..8 {
                j[(2 * row, c)] = ju[c];
                j[(2 * row + 1, c)] = jv[c];
            }
            r[2 * row] = u - t.0;
            r[2 * row + 1] = v - t.1;
        }
        rss = r.norm_squared();
        let jt = j.transpose();
        jtj = SMatrix::<f64, 8, 8>::from_iterator((&jt * &j).iter().copied());
        let step = (jtj + SMatrix::<f64, 8, 8>::identity() * (1e-12 * jtj.trace()))
            .lu()
            .solve(&SVector::<f64, 8>::from_iterator(
                (&jt * &r).iter().copied(),
            ))?;
        let next: Vec<f64> = params(&h)
            .iter()
            .zip(step.iter())
            .map(|(a, d)| a - d)
            .collect();
        h = from_params(&next);
        if step.norm() < 1e-12 {
            break;
        }
    }
    let dof = (2 * m - 8) as f64;
    let s2 = rss / dof;
    let cov = jtj.try_inverse()? * s2;
    Some(HomographyFit {
        hn: h,
        left_norm: ln,
        right_norm: rn,
        cov,
        inliers: idx,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_homography_is_recovered_through_outliers() {
        // A rectified-stereo-like map: shift by -85 px, a slight slant and perspective.
        let truth = Matrix3::new(1.03, 0.02, -85.0, 0.001, 1.0, 0.3, 2e-5, 1e-5, 1.0);
        let mut rng = SplitMix(3);
        let mut unit = || rng.next() as f64 / u64::MAX as f64;
        let mut matches = Vec::new();
        let mut outlier = Vec::new();
        for k in 0..60 {
            let l = (500.0 + 100.0 * unit(), 300.0 + 80.0 * unit());
            let (u, v) = apply(&truth, l);
            let bad = k % 3 == 0; // a third of the matches are wrong
            let r = if bad {
                (u + 5.0 + 40.0 * unit(), v + 4.0 * (unit() - 0.5))
            } else {
                (u + 0.4 * (unit() - 0.5), v + 0.4 * (unit() - 0.5))
            };
            matches.push(Correspondence { left: l, right: r });
            outlier.push(bad);
        }
        let p = RansacParams {
            threshold: 1.0,
            max_iterations: 500,
            confidence: 0.999,
            seed: 1,
        };
        let fit = fit_homography(&matches, &p, 6).expect("a fit");
        for (i, &bad) in outlier.iter().enumerate() {
            assert_eq!(fit.inliers.contains(&i), !bad, "match {i}");
        }
        let c = (550.0, 340.0);
        let (u, v) = fit.map(c);
        let (tu, tv) = apply(&truth, c);
        let sigma = fit.map_sigma_x(c);
        assert!(
            (u - tu).abs() < 0.1 && (v - tv).abs() < 0.1,
            "{u} {v} vs {tu} {tv}"
        );
        // Uniform noise of +-0.2 px: sigma 0.115 px a coordinate; 40 points put the centre's at a
        // few hundredths of a pixel, and the error within a few of those.
        assert!(sigma > 0.005 && sigma < 0.08, "sigma {sigma}");
        assert!((u - tu).abs() < 4.0 * sigma, "{} vs sigma {sigma}", u - tu);
        // The same seed gives the same fit.
        let again = fit_homography(&matches, &p, 6).expect("a fit");
        assert_eq!(again.inliers, fit.inliers);
        assert_eq!(again.map(c), fit.map(c));
    }
}
