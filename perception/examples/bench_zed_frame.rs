//! Times what a ZED 2 frame costs before matching: the 2560x720 side-by-side YUYV frame split into
//! two RGB images (`drivers::camera::zed2::yuyv::split`, BT.601 limited range) and both rectified
//! (`Rectification::rectify_pair`), on one thread; and writes what OpenCV needs to do the same with
//! `cvtColor(COLOR_YUV2RGB_YUYV)` and `remap` on the very same maps. Run by scripts/bench_zed_frame.py,
//! which prints the ratio.
//!
//! `bench_zed_frame OUT_DIR [ITERATIONS]` writes `frame.yuyv` (the frame, deterministic texture),
//! `map_left.f32`, `map_right.f32` (OpenCV's `CV_32FC2` maps, as bench_remap writes them),
//! `ours_left.png`, `ours_right.png` (our rectified pair), and prints one JSON line: seconds per frame
//! (median and best of ITERATIONS, default 50) and the best time of the split and conversion alone.

use drivers::camera::StereoCalibration;
use drivers::camera::zed2::yuyv;
use image::RgbImage;
use perception::Rectification;
use std::path::PathBuf;
use std::time::Instant;

/// A deterministic YUYV frame `width` x `height` with texture at every scale.
fn frame(width: usize, height: usize) -> Vec<u8> {
    let hash = |x: usize, y: usize, k: u32| {
        let mut h = (x as u32).wrapping_mul(0x9E37_79B9) ^ (y as u32).wrapping_mul(0x85EB_CA6B) ^ k;
        h ^= h >> 15;
        h = h.wrapping_mul(0x2C1B_3C6D);
        h ^= h >> 12;
        (h & 0xFF) as u8
    };
    let mut f = vec![0u8; 2 * width * height];
    for y in 0..height {
        for x in 0..width {
            let i = 2 * (y * width + x);
            f[i] = 16 + (u32::from(hash(x, y, 1)) * 219 / 255) as u8;
            f[i + 1] = 16 + (u32::from(hash(x / 8, y / 8, 2 + (x % 2) as u32)) * 224 / 255) as u8;
        }
    }
    f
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
            .ok_or("usage: bench_zed_frame OUT_DIR [ITERATIONS]")?,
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
    let (w, h) = (2 * cal.left.width, cal.left.height);
    let yuyv_frame = frame(w as usize, h as usize);
    std::fs::write(out.join("frame.yuyv"), &yuyv_frame)?;
    write_map(&out.join("map_left.f32"), &rect.sample_positions(false))?;
    write_map(&out.join("map_right.f32"), &rect.sample_positions(true))?;
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let (mut left, mut right) = (RgbImage::new(0, 0), RgbImage::new(0, 0));
    let mut run = || -> Result<(RgbImage, RgbImage), yuyv::FrameSizeError> {
        yuyv::split(&yuyv_frame, w, h, &mut left, &mut right)?;
        Ok(rect.rectify_pair(&left, &right))
    };
    let (ours_left, ours_right) = one.install(&mut run)?;
    ours_left.save(out.join("ours_left.png"))?;
    ours_right.save(out.join("ours_right.png"))?;
    let mut times = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let start = Instant::now();
        std::hint::black_box(one.install(&mut run)?);
        times.push(start.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    // The split and conversion alone, to tell where the time goes.
    let mut split_times = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let start = Instant::now();
        yuyv::split(&yuyv_frame, w, h, &mut left, &mut right)?;
        std::hint::black_box((&left, &right));
        split_times.push(start.elapsed().as_secs_f64());
    }
    split_times.sort_by(f64::total_cmp);
    println!(
        "{{\"width\": {w}, \"height\": {h}, \"iterations\": {iterations}, \"median_s\": {:.6e}, \
         \"best_s\": {:.6e}, \"split_best_s\": {:.6e}, \"threads\": 1}}",
        times[times.len() / 2],
        times[0],
        split_times[0]
    );
    Ok(())
}
