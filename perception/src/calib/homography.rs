//! Plane-to-image homographies by the normalised direct linear transform (Hartley's normalisation),
//! the first step of Zhang (2000), "A flexible new technique for camera calibration", IEEE TPAMI 22(11).

use nalgebra::{DMatrix, Matrix3, Point2, SymmetricEigen};

fn normaliser(p: &[Point2<f64>]) -> Matrix3<f64> {
    let n = p.len() as f64;
    let (mx, my) = p
        .iter()
        .fold((0.0, 0.0), |(a, b), q| (a + q.x / n, b + q.y / n));
    let d = p
        .iter()
        .map(|q| ((q.x - mx).powi(2) + (q.y - my).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    let s = if d > 0.0 {
        std::f64::consts::SQRT_2 / d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
}

/// The homography `H` with `image ~ H [X, Y, 1]^T` for board points `(X, Y)`, scaled so that
/// `H[(2, 2)] = 1`; `None` with fewer than 4 points or a degenerate configuration.
pub fn fit(board: &[Point2<f64>], image: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if board.len() < 4 || board.len() != image.len() {
        return None;
    }
    let (nb, ni) = (normaliser(board), normaliser(image));
    let mut a = DMatrix::zeros(2 * board.len(), 9);
    for (k, (b, i)) in board.iter().zip(image).enumerate() {
        let b = nb.transform_point(b);
        let i = ni.transform_point(i);
        let row0 = [b.x, b.y, 1.0, 0.0, 0.0, 0.0, -i.x * b.x, -i.x * b.y, -i.x];
        let row1 = [0.0, 0.0, 0.0, b.x, b.y, 1.0, -i.y * b.x, -i.y * b.y, -i.y];
        for c in 0..9 {
            a[(2 * k, c)] = row0[c];
            a[(2 * k + 1, c)] = row1[c];
        }
    }
    let eig = SymmetricEigen::new(a.transpose() * &a);
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let h = eig.eigenvectors.column(k);
    let hn = Matrix3::from_row_slice(h.as_slice());
    let h = ni.try_inverse()? * hn * nb;
    (h[(2, 2)].abs() > 1e-12).then(|| h / h[(2, 2)])
}
