//! Chessboard detection: X-corner candidates, grid assembly for a known board, OpenCV's ordering.
//!
//! 1. Candidates: the saddle response `Ixy^2 - Ixx Iyy` of the Hessian of the Gaussian-blurred image
//!    (positive only at saddle points), kept where it is a local maximum, and only where a circle
//!    around it reads dark, bright, dark, bright (four sign changes) with opposite points alike
//!    (point symmetry), which rejects edges, blobs, the L-shaped corners on the board's border and
//!    the junctions of a narrow margin with the board's dark edge.
//! 2. Grid: from a seed and its two nearest non-collinear neighbours, the grid grows node by node,
//!    predicting each neighbour from the local step vectors (so perspective is followed), until no
//!    candidate fits. A grid of exactly `cols x rows` nodes is the board.
//! 3. Order, as `cv::findChessboardCorners`: row by row, `cols` corners a row, with the rows turning
//!    clockwise on the image (x right, y down); of the two 180-degree orders, the one whose first
//!    corner touches a light outer square (OpenCV's on its sample images). Boards with `cols + rows`
//!    even look the same turned by 180 degrees; for them the first corner is the top-left one.
//! 4. Every corner is refined with [`super::subpix::refine`].

use super::subpix::{GrayF, refine};
use nalgebra::{Point2, Vector2};
use std::collections::{HashMap, VecDeque};

/// A chessboard by its inner corners: `cols` a row, `rows` rows (OpenCV's `patternSize`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Board {
    pub cols: usize,
    pub rows: usize,
}

impl std::str::FromStr for Board {
    type Err = String;

    /// Parses `COLSxROWS`, e.g. `9x6`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (c, r) = s
            .split_once(['x', 'X'])
            .ok_or_else(|| format!("board {s:?}: expected COLSxROWS, e.g. 9x6"))?;
        let parse = |v: &str| v.trim().parse::<usize>().ok().filter(|n| *n >= 2);
        match (parse(c), parse(r)) {
            (Some(cols), Some(rows)) => Ok(Self { cols, rows }),
            _ => Err(format!(
                "board {s:?}: expected two counts of inner corners, each at least 2"
            )),
        }
    }
}

/// Why no board was found in an image.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum NotFound {
    #[error("only {found} chessboard-corner candidates, {needed} needed")]
    TooFewCorners { found: usize, needed: usize },
    #[error("no {cols}x{rows} grid of corners (largest grid: {largest} corners)")]
    NoGrid {
        cols: usize,
        rows: usize,
        largest: usize,
    },
}

/// The board's corners, ordered as OpenCV's `findChessboardCorners`, refined to sub-pixel.
pub fn find_corners(img: &image::GrayImage, board: Board) -> Result<Vec<Point2<f64>>, NotFound> {
    let g = GrayF::from_image(img);
    let cands = candidates(&g);
    let needed = board.cols * board.rows;
    if cands.len() < needed {
        return Err(NotFound::TooFewCorners {
            found: cands.len(),
            needed,
        });
    }
    let mut largest = 0;
    for seed in 0..cands.len().min(40) {
        let grid = grow(&cands, seed);
        largest = largest.max(grid.len());
        let mut boards = windows(&cands, &grid, board)
            .into_iter()
            .filter(|pts| is_checkered(&g, pts, board.cols));
        if let (Some(pts), None) = (boards.next(), boards.next())
            && let Some(ordered) = orient(&g, pts, board)
        {
            let spacing = ordered
                .windows(2)
                .map(|w| (w[1] - w[0]).norm())
                .fold(f64::INFINITY, f64::min);
            // OpenCV's stereo_calib window (11), but never reaching the next corner.
            let half = ((spacing * 0.5) as usize).clamp(3, 11);
            return Ok(ordered
                .iter()
                .map(|p| refine(&g, *p, half, 30, 0.01).unwrap_or(*p))
                .collect());
        }
    }
    Err(NotFound::NoGrid {
        cols: board.cols,
        rows: board.rows,
        largest,
    })
}

fn blur(g: &GrayF, sigma: f64) -> GrayF {
    let r = (3.0 * sigma).ceil() as i64;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-((i * i) as f64) / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let s: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / s).collect();
    let (w, h) = (g.width as i64, g.height as i64);
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        let mut out = vec![0.0; src.len()];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (i, kv) in k.iter().enumerate() {
                    let o = i as i64 - r;
                    let (xx, yy) = if horizontal {
                        ((x + o).clamp(0, w - 1), y)
                    } else {
                        (x, (y + o).clamp(0, h - 1))
                    };
                    acc += kv * src[(yy * w + xx) as usize];
                }
                out[(y * w + x) as usize] = acc;
            }
        }
        out
    };
    let tmp = pass(&g.data, true);
    GrayF {
        width: g.width,
        height: g.height,
        data: pass(&tmp, false),
    }
}

/// X-corner candidates, strongest first, refined with a small window.
fn candidates(g: &GrayF) -> Vec<Point2<f64>> {
    let b = blur(g, 1.5);
    let (w, h) = (g.width, g.height);
    let mut s = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let c = b.at(x, y);
            let ixx = b.at(x + 1, y) - 2.0 * c + b.at(x - 1, y);
            let iyy = b.at(x, y + 1) - 2.0 * c + b.at(x, y - 1);
            let ixy = (b.at(x + 1, y + 1) - b.at(x + 1, y - 1) - b.at(x - 1, y + 1)
                + b.at(x - 1, y - 1))
                * 0.25;
            s[y * w + x] = (ixy * ixy - ixx * iyy).max(0.0);
        }
    }
    let max = s.iter().copied().fold(0.0f32, f32::max);
    if max <= 0.0 {
        return Vec::new();
    }
    let (nms, margin) = (4usize, 8usize);
    let mut found: Vec<(f32, Point2<f64>)> = Vec::new();
    for y in margin..h.saturating_sub(margin) {
        for x in margin..w.saturating_sub(margin) {
            let v = s[y * w + x];
            if v < 0.01 * max {
                continue;
            }
            let is_max = (y - nms..=y + nms).all(|yy| {
                (x - nms..=x + nms).all(|xx| {
                    let o = s[yy * w + xx];
                    o < v || (o == v && (yy, xx) >= (y, x))
                })
            });
            if is_max && is_x_corner(g, x as f64, y as f64) {
                let p = Point2::new(x as f64, y as f64);
                found.push((v, refine(g, p, 3, 10, 0.05).unwrap_or(p)));
            }
        }
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Grid growth is quadratic in the candidates: keep the strongest on very busy images.
    found.truncate(MAX_CANDIDATES);
    found.into_iter().map(|(_, p)| p).collect()
}

/// Four alternations of dark and bright, point-symmetric, on circles of radius 4 and 6 around
/// `(x, y)`.
fn is_x_corner(g: &GrayF, x: f64, y: f64) -> bool {
    [4.0, 6.0].iter().all(|&r| {
        let n = 32;
        let ring: Option<Vec<f64>> = (0..n)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / n as f64;
                g.sample(x + r * a.cos(), y + r * a.sin())
            })
            .collect();
        let Some(ring) = ring else { return false };
        let (lo, hi) = ring
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
        if hi - lo < 20.0 {
            return false;
        }
        let mid = 0.5 * (lo + hi);
        let band = 0.15 * (hi - lo);
        let class = |v: f64| {
            if v > mid + band {
                1i8
            } else if v < mid - band {
                -1
            } else {
                0
            }
        };
        // An X-corner is point-symmetric (both board edges pass straight through it): opposite
        // samples read the same. The junctions on a board's border, where the white margin is narrow
        // and the board's dark edge shows beyond it, have four alternations too, but a whole
        // quadrant breaks the symmetry. A few mismatches allow for the integer centre.
        let mismatched = (0..n / 2)
            .filter(|&i| class(ring[i]) * class(ring[i + n / 2]) < 0)
            .count();
        if mismatched > n / 8 {
            return false;
        }
        // Hysteresis: a side changes only when the sample clears the band.
        let mut side = 0i8;
        let mut first = 0i8;
        let mut changes = 0;
        for v in ring.iter().chain(ring.iter()) {
            let s = class(*v);
            if s != 0 && s != side {
                if side != 0 {
                    changes += 1;
                } else {
                    first = s;
                }
                side = s;
            }
        }
        // Twice round the circle: four changes a turn, after the first side was set.
        first != 0 && (7..=8).contains(&changes)
    })
}

/// At most this many candidates go to grid assembly.
const MAX_CANDIDATES: usize = 1500;

type Grid = HashMap<(i64, i64), usize>;

/// Grows a grid from candidate `seed`.
fn grow(c: &[Point2<f64>], seed: usize) -> Grid {
    let mut grid = Grid::new();
    let p0 = c[seed];
    let mut near: Vec<(f64, usize)> = (0..c.len())
        .filter(|&i| i != seed)
        .map(|i| ((c[i] - p0).norm(), i))
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    let Some(&(_, n1)) = near.first() else {
        return grid;
    };
    let u = c[n1] - p0;
    let Some(&(_, n2)) = near.iter().take(6).find(|(_, i)| {
        let v = c[*i] - p0;
        (u.dot(&v) / (u.norm() * v.norm())).abs() < 0.5
    }) else {
        return grid;
    };
    let v = c[n2] - p0;
    let mut used = vec![false; c.len()];
    used[seed] = true;
    grid.insert((0, 0), seed);
    let mut queue = VecDeque::from([((0i64, 0i64), u, v)]);
    while let Some(((i, j), u, v)) = queue.pop_front() {
        let p = c[grid[&(i, j)]];
        for (di, dj) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
            let key = (i + di, j + dj);
            if grid.contains_key(&key) {
                continue;
            }
            let step: Vector2<f64> = u * di as f64 + v * dj as f64;
            let pred = p + step;
            let tol = 0.3 * step.norm();
            let best = (0..c.len())
                .filter(|&k| !used[k])
                .map(|k| ((c[k] - pred).norm(), k))
                .filter(|(d, _)| *d < tol)
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((_, k)) = best {
                used[k] = true;
                grid.insert(key, k);
                let actual = c[k] - p;
                let (nu, nv) = if di != 0 {
                    (actual * di as f64, v)
                } else {
                    (u, actual * dj as f64)
                };
                queue.push_back((key, nu, nv));
            }
        }
    }
    grid
}

/// Every completely filled `cols x rows` window of the grid (either way round), row-major.
fn windows(c: &[Point2<f64>], grid: &Grid, board: Board) -> Vec<Vec<Point2<f64>>> {
    if grid.len() < board.cols * board.rows {
        return Vec::new();
    }
    let (imin, imax) = grid
        .keys()
        .fold((i64::MAX, i64::MIN), |(a, b), k| (a.min(k.0), b.max(k.0)));
    let (jmin, jmax) = grid
        .keys()
        .fold((i64::MAX, i64::MIN), |(a, b), k| (a.min(k.1), b.max(k.1)));
    let (cols, rows) = (board.cols as i64, board.rows as i64);
    let mut out = Vec::new();
    for transposed in [false, true] {
        let (ni, nj) = if transposed {
            (rows, cols)
        } else {
            (cols, rows)
        };
        for i0 in imin..=imax - ni + 1 {
            for j0 in jmin..=jmax - nj + 1 {
                let pts: Option<Vec<Point2<f64>>> = (0..rows)
                    .flat_map(|r| (0..cols).map(move |q| (q, r)))
                    .map(|(q, r)| {
                        let key = if transposed {
                            (i0 + r, j0 + q)
                        } else {
                            (i0 + q, j0 + r)
                        };
                        grid.get(&key).map(|k| c[*k])
                    })
                    .collect();
                out.extend(pts);
            }
        }
        if cols == rows {
            break;
        }
    }
    out
}

/// The squares between the corners alternate dark and bright, as on a chessboard.
fn is_checkered(g: &GrayF, pts: &[Point2<f64>], cols: usize) -> bool {
    let rows = pts.len() / cols;
    let mut vals = [Vec::new(), Vec::new()];
    for r in 0..rows - 1 {
        for q in 0..cols - 1 {
            let i = r * cols + q;
            let centre = Point2::from(
                (pts[i].coords
                    + pts[i + 1].coords
                    + pts[i + cols].coords
                    + pts[i + cols + 1].coords)
                    * 0.25,
            );
            match g.sample(centre.x, centre.y) {
                Some(v) => vals[(q + r) % 2].push(v),
                None => return false,
            }
        }
    }
    let range = |v: &[f64]| {
        v.iter()
            .fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(*x), h.max(*x)))
    };
    let ((lo0, hi0), (lo1, hi1)) = (range(&vals[0]), range(&vals[1]));
    lo0 > hi1 + 10.0 || lo1 > hi0 + 10.0
}

/// Orders a board window as OpenCV does (see the module notes).
fn orient(g: &GrayF, mut pts: Vec<Point2<f64>>, board: Board) -> Option<Vec<Point2<f64>>> {
    let (cols, rows) = (board.cols, board.rows);
    let idx = |q: usize, r: usize| r * cols + q;
    let du = pts[idx(cols - 1, 0)] - pts[0];
    let dv = pts[idx(0, rows - 1)] - pts[0];
    if du.x * dv.y - du.y * dv.x < 0.0 {
        // Mirror the rows so that they turn clockwise.
        pts = (0..rows)
            .flat_map(|r| (0..cols).map(move |q| (q, rows - 1 - r)))
            .map(|(q, r)| pts[idx(q, r)])
            .collect();
    }
    let turn = if (cols + rows) % 2 == 1 {
        // The square inside the first corner is dark, its neighbour along the row bright.
        let centre = |i: usize| {
            Point2::from(
                (pts[i].coords
                    + pts[i + 1].coords
                    + pts[i + cols].coords
                    + pts[i + cols + 1].coords)
                    * 0.25,
            )
        };
        match (g.sample_point(centre(0)), g.sample_point(centre(1))) {
            (Some(first), Some(next)) => first > next,
            _ => return None,
        }
    } else {
        let last = pts[pts.len() - 1];
        last.x + last.y < pts[0].x + pts[0].y
    };
    if turn {
        pts.reverse();
    }
    repair(&mut pts, cols);
    Some(pts)
}

/// Replaces a corner that strays from the straight-line extrapolation of its row and column
/// neighbours (a false candidate taken in the grid) by that extrapolation.
fn repair(pts: &mut [Point2<f64>], cols: usize) {
    let rows = pts.len() / cols;
    for r in 0..rows {
        for q in 0..cols {
            let at = |q: usize, r: usize| pts[r * cols + q];
            let mut preds = Vec::new();
            if q >= 2 {
                preds.push(at(q - 1, r) + (at(q - 1, r) - at(q - 2, r)));
            }
            if q + 2 < cols {
                preds.push(at(q + 1, r) + (at(q + 1, r) - at(q + 2, r)));
            }
            if r >= 2 {
                preds.push(at(q, r - 1) + (at(q, r - 1) - at(q, r - 2)));
            }
            if r + 2 < rows {
                preds.push(at(q, r + 1) + (at(q, r + 1) - at(q, r + 2)));
            }
            let Some(spacing) = [
                (q > 0).then(|| (at(q - 1, r) - at(q, r)).norm()),
                (q + 1 < cols).then(|| (at(q + 1, r) - at(q, r)).norm()),
            ]
            .into_iter()
            .flatten()
            .reduce(f64::min) else {
                continue;
            };
            let p = at(q, r);
            let near = preds
                .iter()
                .filter(|e| (*e - p).norm() < 0.3 * spacing)
                .count();
            if !preds.is_empty() && near == 0 {
                let n = preds.len() as f64;
                pts[r * cols + q] =
                    Point2::from(preds.iter().map(|e| e.coords).sum::<Vector2<f64>>() / n);
            }
        }
    }
}

impl GrayF {
    fn sample_point(&self, p: Point2<f64>) -> Option<f64> {
        self.sample(p.x, p.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOARD: Board = Board { cols: 9, rows: 6 };

    #[test]
    fn parses_board_sizes() {
        assert_eq!("9x6".parse::<Board>(), Ok(BOARD));
        assert!("9".parse::<Board>().is_err());
        assert!("1x6".parse::<Board>().is_err());
    }

    #[test]
    fn a_blank_image_has_no_board() {
        for (w, h) in [(64, 48), (0, 5), (5, 0), (2, 2)] {
            let img = image::GrayImage::from_pixel(w, h, image::Luma([128]));
            assert!(matches!(
                find_corners(&img, BOARD),
                Err(NotFound::TooFewCorners { found: 0, .. })
            ));
        }
    }

    /// OpenCV's sample (opencv-doc, installed by scripts/deps.d/calib.sh), turned by 90 and 180
    /// degrees: the same physical corner comes first.
    #[test]
    fn order_follows_the_board_not_the_image() {
        let path = "/usr/share/doc/opencv-doc/examples/data/left01.jpg";
        let img = crate::calib::load_gray(std::path::Path::new(path)).unwrap();
        let (w, h) = (f64::from(img.width()), f64::from(img.height()));
        let base = find_corners(&img, BOARD).unwrap();
        type Map = fn(&Point2<f64>, f64, f64) -> Point2<f64>;
        let quarter: Map = |p, _w, h| Point2::new(h - 1.0 - p.y, p.x);
        let half: Map = |p, w, h| Point2::new(w - 1.0 - p.x, h - 1.0 - p.y);
        let turned = [
            (image::imageops::rotate90(&img), quarter),
            (image::imageops::rotate180(&img), half),
        ];
        for (img, map) in turned {
            let got = find_corners(&img, BOARD).unwrap();
            for (a, b) in base.iter().zip(&got) {
                assert!((map(a, w, h) - b).norm() < 0.05, "{a} -> {b}");
            }
        }
    }
}
