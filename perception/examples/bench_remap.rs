//! Times `Rectification::rectify_pair` on a 1280x720 RGB pair of the simulated ZED 2 rig and writes
//! what OpenCV needs to time its own remap on the very same maps: run by scripts/bench_remap.py,
//! which prints the ratio (a speed figure is a ratio against a named reference in one run).
//!
//! `bench_remap OUT_DIR [ITERATIONS]` writes `left.png`, `right.png` (the source pair, deterministic
//! texture), `map_left.f32`, `map_right.f32` (interleaved x, y per rectified pixel, little-endian
//! `f32`, -1 outside: OpenCV's `CV_32FC2` map), `ours_left.png`, `ours_right.png` (our rectified
//! pair), and prints one JSON line: the seconds per pair (median and best of ITERATIONS, default 50)
//! and rayon's thread count.

use drivers::camera::StereoCalibration;
use image::RgbImage;
use perception::Rectification;
use std::path::PathBuf;
use std::time::Instant;

/// A deterministic image with texture at every scale: a hash of the pixel's coordinates at three
/// cell sizes, one per channel mix.
fn texture(width: u32, height: u32, salt: u32) -> RgbImage {
    let hash = |x: u32, y: u32, k: u32| {
        let mut h = x.wrapping_mul(0x9E37_79B9) ^ y.wrapping_mul(0x85EB_CA6B) ^ k ^ salt;
        h ^= h >> 15;
        h = h.wrapping_mul(0x2C1B_3C6D);
        h ^= h >> 12;
        (h & 0xFF) as u8
    };
    RgbImage::from_fn(width, height, |x, y| {
        image::Rgb([
            hash(x, y, 1),
            hash(x / 4, y / 4, 2),
            hash(x / 16, y / 16, 3),
        ])
    })
}

fn write_map(path: &PathBuf, map: &[[f32; 2]]) -> std::io::Result<()> {
    let bytes: Vec<u8> = map
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    std::fs::write(path, bytes)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(
        args.next()
            .ok_or("usage: bench_remap OUT_DIR [ITERATIONS]")?,
    );
    let iterations: usize = match args.next() {
        Some(n) => n
            .parse()
            .map_err(|_| format!("ITERATIONS {n:?}: expected a positive count"))?,
        None => 50,
    };
    if iterations == 0 {
        return Err("ITERATIONS must be at least 1".into());
    }
    std::fs::create_dir_all(&out)?;
    let cal = StereoCalibration::zed2_hd();
    let rect = Rectification::new(&cal);
    let (left, right) = (
        texture(cal.left.width, cal.left.height, 11),
        texture(cal.right.width, cal.right.height, 23),
    );
    left.save(out.join("left.png"))?;
    right.save(out.join("right.png"))?;
    write_map(&out.join("map_left.f32"), &rect.sample_positions(false))?;
    write_map(&out.join("map_right.f32"), &rect.sample_positions(true))?;

    let (ours_left, ours_right) = rect.rectify_pair(&left, &right);
    ours_left.save(out.join("ours_left.png"))?;
    ours_right.save(out.join("ours_right.png"))?;
    let mut times: Vec<f64> = (0..iterations)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(rect.rectify_pair(&left, &right));
            start.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    println!(
        "{{\"width\": {}, \"height\": {}, \"iterations\": {iterations}, \"median_s\": {:.6e}, \
         \"best_s\": {:.6e}, \"threads\": {}}}",
        rect.width,
        rect.height,
        times[times.len() / 2],
        times[0],
        rayon::current_num_threads()
    );
    Ok(())
}
