//! A labelled detection data set of the virtual row: left-camera renders and YOLO labels.
//!
//! `firmware_stub dataset --crop C|all --images N --seed S --out DIR [--split train|val]
//! [--width 640 --height 360] [--domain nominal|shifted]` writes `DIR/images/SPLIT/DOMAIN-SEED.png`,
//! `DIR/labels/SPLIT/DOMAIN-SEED.txt` (one `class cx cy w h` line a target, normalised to the image,
//! the layout of the ultralytics tools) and `DIR/data.yaml` naming the splits present and the
//! classes, in [`CLASSES`] order. Files are named by domain and scene seed, so runs of both domains
//! (or of other seeds) into one folder make one data set.
//!
//! Image `k` shows the row of one crop (`--crop all` cycles through the four) generated with scene
//! seed `S + k` in the nominal or the shifted domain (`--domain`, [`crate::world`]'s module doc),
//! which also draws everything else about the view: 8-14 targets, sun or shade, the
//! lens (the ZED 2 left camera with its distortion, or the same camera without distortion, which is
//! what the rectified image looks like) and the camera pose (the scan view at (0.08, 0, 0.46) m
//! looking along base +x, moved up to 40 mm and turned up to 4 degrees in yaw and pitch, 2 in roll).
//! The intrinsics are the ZED 2 HD ones scaled to the requested size. Leaves occlude the targets as
//! the world generator grows them.
//!
//! Boxes are those of the *visible* part of each target: the extent of its pixels in the renderer's
//! id map (pixel-centre rays). A target with fewer than [`MIN_VISIBLE_SHARE`] of the image's pixels
//! in view (115 px at 1280x720, 29 px at 640x360: under 2 % of a mid-sized tomato's disc and a fifth
//! of a sugarcane node's band at 0.5 m) is left out of the labels; [`Sample::ignored`] keeps it, so that a
//! benchmark neither rewards nor punishes a detection of it (PASCAL VOC's "difficult" objects).
//!
//! Seeds: the training scenes start at [`TRAINING_SEEDS`]; benchmarks draw held-out scenes below it.

use crate::render::{IdMap, RenderOptions, StereoRenderer};
use crate::world::{Domain, Light, RowConfig, World, WorldError};
use anyhow::{Context, bail};
use drivers::camera::{Distortion, Intrinsics, StereoCalibration};
use drivers::crop::Crop;
use image::RgbImage;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Class index = position here (the crop order the rest of the workspace uses).
pub const CLASSES: [Crop; 4] = Crop::ALL;
/// The first scene seed of training data; held-out scenes use seeds below it.
pub const TRAINING_SEEDS: u64 = 100_000;
/// Least share of the image's pixels a target must show to be labelled.
pub const MIN_VISIBLE_SHARE: f64 = 1.0 / 8000.0;
/// Targets a scene, drawn uniformly (12 always fit, see [`RowConfig`]).
const TARGETS: std::ops::RangeInclusive<usize> = 8..=14;

#[derive(clap::Args, Debug)]
pub struct DatasetArgs {
    /// tomato | sugarcane | goji | camellia | all (cycles through the four).
    #[arg(long, default_value = "all")]
    pub crop: String,
    /// Images to write.
    #[arg(long)]
    pub images: usize,
    /// Scene seed of the first image (image k uses seed + k).
    #[arg(long, default_value_t = TRAINING_SEEDS)]
    pub seed: u64,
    /// Output folder (created); images and labels go under images/SPLIT and labels/SPLIT.
    #[arg(long)]
    pub out: PathBuf,
    /// The split to write (train, val, test).
    #[arg(long, default_value = "train")]
    pub split: String,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 360)]
    pub height: u32,
    /// nominal | shifted: the row of today, or shapes, colours, light and camera beyond it.
    #[arg(long, value_enum, default_value_t = Domain::Nominal)]
    pub domain: Domain,
}

/// A box in image pixels (pixel edges: a single pixel at (x, y) is `[x, y, x + 1, y + 1]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Labelled {
    pub class: usize,
    pub target_id: usize,
    pub x1: f64,
    pub y1: f64,
    pub x2: f64,
    pub y2: f64,
    pub visible_px: usize,
}

/// One rendered view and its boxes.
#[derive(Clone, Debug)]
pub struct Sample {
    pub crop: Crop,
    pub seed: u64,
    pub light: Light,
    pub distorted: bool,
    pub image: RgbImage,
    /// Targets showing at least [`MIN_VISIBLE_SHARE`] of the image.
    pub labels: Vec<Labelled>,
    /// Targets in view but too hidden to be labelled.
    pub ignored: Vec<Labelled>,
    /// Which target each pixel shows (id + 1, 0 for none): the truth of a mask.
    pub ids: IdMap,
}

/// Box (inclusive pixel extents `[x0, y0, x1, y1]`) and pixel count of every non-zero id of an id map
/// (`ids` row by row, `width` a row: a [`crate::render::IdMap`]'s, or one resampled into a rectified image).
pub fn visible_boxes(ids: &[u32], width: u32) -> BTreeMap<u32, ([u32; 4], usize)> {
    let mut out: BTreeMap<u32, ([u32; 4], usize)> = BTreeMap::new();
    for (i, &id) in ids.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let (x, y) = (i as u32 % width, i as u32 / width);
        let e = out.entry(id).or_insert(([x, y, x, y], 0));
        e.0 = [e.0[0].min(x), e.0[1].min(y), e.0[2].max(x), e.0[3].max(y)];
        e.1 += 1;
    }
    out
}

/// The ZED 2 HD camera scaled to `width x height` (pixel centres kept: `c' = (c + 0.5) s - 0.5`).
fn scaled(cam: &Intrinsics, width: u32, height: u32, distorted: bool) -> Intrinsics {
    let (sx, sy) = (
        width as f64 / cam.width as f64,
        height as f64 / cam.height as f64,
    );
    Intrinsics {
        width,
        height,
        fx: cam.fx * sx,
        fy: cam.fy * sy,
        cx: (cam.cx + 0.5) * sx - 0.5,
        cy: (cam.cy + 0.5) * sy - 0.5,
        distortion: if distorted {
            cam.distortion
        } else {
            Distortion::default()
        },
    }
}

/// Renders labelled views of any crop at one image size.
#[derive(Debug)]
pub struct Generator {
    /// With the ZED 2 distortion, and without.
    distorted: StereoRenderer,
    pinhole: StereoRenderer,
    domain: Domain,
}

impl Generator {
    pub fn new(width: u32, height: u32) -> anyhow::Result<Self> {
        if !(32..=4096).contains(&width) || !(32..=4096).contains(&height) {
            bail!("image size {width}x{height}: expected 32-4096 pixels a side");
        }
        let rig = |distorted: bool| {
            let mut cal = StereoCalibration::zed2_hd();
            cal.left = scaled(&cal.left, width, height, distorted);
            cal.right = scaled(&cal.right, width, height, distorted);
            StereoRenderer::new(cal, RenderOptions::default())
        };
        Ok(Self {
            distorted: rig(true),
            pinhole: rig(false),
            domain: Domain::Nominal,
        })
    }

    /// The same generator drawing rows of `domain`.
    pub fn in_domain(self, domain: Domain) -> Self {
        Self { domain, ..self }
    }

    /// The view of scene `seed` of `crop` (see the module doc for what the seed draws).
    pub fn sample(&self, crop: Crop, seed: u64) -> anyhow::Result<Sample> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0da7_a5e7);
        let mut row = RowConfig::new(crop, rng.random_range(TARGETS), seed);
        row.domain = self.domain;
        row.light = if rng.random::<bool>() {
            Light::Sun
        } else {
            Light::Shade
        };
        let distorted = rng.random::<bool>();
        let mut jitter = |a: f64| rng.random_range(-a..=a);
        let (dx, dy, dz) = (jitter(0.04), jitter(0.04), jitter(0.04));
        let (yaw, pitch, roll) = (
            jitter(4f64.to_radians()),
            jitter(4f64.to_radians()),
            jitter(2f64.to_radians()),
        );
        let world = match World::generate(&row) {
            Err(WorldError::TooMany { .. } | WorldError::Crowded { .. }) => {
                row.targets = 12;
                World::generate(&row)
            }
            other => other,
        }
        .with_context(|| format!("{crop} scene seed {seed}"))?;
        // Base frame: x forward, y left, z up. Camera: x right, y down, z forward.
        let forward = Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        );
        let turn = Rotation3::from_euler_angles(roll, pitch, yaw);
        let r = turn * Rotation3::from_matrix_unchecked(forward);
        let camera = Isometry3::from_parts(
            Translation3::from(Vector3::new(0.08 + dx, dy, 0.46 + dz)),
            UnitQuaternion::from_rotation_matrix(&r),
        );
        let renderer = if distorted {
            &self.distorted
        } else {
            &self.pinhole
        };
        let (image, ids) = renderer.render_left(&world, &camera, seed);
        let class = CLASSES
            .iter()
            .position(|&c| c == crop)
            .expect("every crop is a class");
        let least = MIN_VISIBLE_SHARE * (ids.width * ids.height) as f64;
        let (mut labels, mut ignored) = (Vec::new(), Vec::new());
        for (id, (b, px)) in visible_boxes(&ids.ids, ids.width) {
            let l = Labelled {
                class,
                target_id: id as usize - 1,
                x1: b[0] as f64,
                y1: b[1] as f64,
                x2: b[2] as f64 + 1.0,
                y2: b[3] as f64 + 1.0,
                visible_px: px,
            };
            if px as f64 >= least {
                labels.push(l);
            } else {
                ignored.push(l);
            }
        }
        Ok(Sample {
            crop,
            seed,
            light: row.light,
            distorted,
            image,
            labels,
            ignored,
            ids,
        })
    }
}

/// The YOLO label file of a sample: `class cx cy w h`, normalised.
pub fn yolo_labels(s: &Sample) -> String {
    let (w, h) = (s.image.width() as f64, s.image.height() as f64);
    let mut out = String::new();
    for l in &s.labels {
        let _ = writeln!(
            out,
            "{} {:.6} {:.6} {:.6} {:.6}",
            l.class,
            (l.x1 + l.x2) / (2.0 * w),
            (l.y1 + l.y2) / (2.0 * h),
            (l.x2 - l.x1) / w,
            (l.y2 - l.y1) / h
        );
    }
    out
}

/// `--crop`: one crop, or all four in turn.
pub fn parse_crops(s: &str) -> anyhow::Result<Vec<Crop>> {
    if s.eq_ignore_ascii_case("all") {
        return Ok(CLASSES.to_vec());
    }
    Ok(vec![
        s.parse::<Crop>()
            .map_err(|e| anyhow::anyhow!("--crop: {e} or all"))?,
    ])
}

/// `data.yaml` for the splits present under `dir/images` (val falls back to train).
fn data_yaml(dir: &Path) -> anyhow::Result<String> {
    let abs = std::fs::canonicalize(dir).with_context(|| format!("{}", dir.display()))?;
    let has = |s: &str| abs.join("images").join(s).is_dir();
    let train = if has("train") { "train" } else { "val" };
    let val = if has("val") { "val" } else { train };
    let mut y = format!(
        "# Written by `firmware_stub dataset`: renders of the virtual row, YOLO labels.\npath: {}\n\
         train: images/{train}\nval: images/{val}\n",
        abs.display()
    );
    if has("test") {
        y += "test: images/test\n";
    }
    y += "names:\n";
    for (i, c) in CLASSES.iter().enumerate() {
        let _ = writeln!(y, "  {i}: {c}");
    }
    Ok(y)
}

pub fn run(args: DatasetArgs) -> anyhow::Result<()> {
    if args.images == 0 {
        bail!("--images 0: expected at least one image");
    }
    if !["train", "val", "test"].contains(&args.split.as_str()) {
        bail!("--split {:?}: expected train, val or test", args.split);
    }
    if args.seed.checked_add(args.images as u64).is_none() {
        bail!("--seed {}: seed + images overflows", args.seed);
    }
    let crops = parse_crops(&args.crop)?;
    let generator = Generator::new(args.width, args.height)?.in_domain(args.domain);
    let images = args.out.join("images").join(&args.split);
    let labels = args.out.join("labels").join(&args.split);
    for d in [&images, &labels] {
        std::fs::create_dir_all(d).with_context(|| format!("{}", d.display()))?;
    }
    let mut count = vec![0usize; CLASSES.len()];
    let (mut hidden, mut empty) = (0usize, 0usize);
    for k in 0..args.images {
        let crop = crops[k % crops.len()];
        let seed = args.seed + k as u64;
        let s = generator.sample(crop, seed)?;
        let name = format!("{}-{seed:06}", args.domain);
        let png = images.join(format!("{name}.png"));
        s.image
            .save(&png)
            .with_context(|| format!("{}", png.display()))?;
        let txt = labels.join(format!("{name}.txt"));
        std::fs::write(&txt, yolo_labels(&s)).with_context(|| format!("{}", txt.display()))?;
        for l in &s.labels {
            count[l.class] += 1;
        }
        hidden += s.ignored.len();
        empty += usize::from(s.labels.is_empty());
        if (k + 1) % 50 == 0 || k + 1 == args.images {
            eprintln!("{}/{} images", k + 1, args.images);
        }
    }
    let yaml = args.out.join("data.yaml");
    std::fs::write(&yaml, data_yaml(&args.out)?).with_context(|| format!("{}", yaml.display()))?;
    let per_class: Vec<String> = CLASSES
        .iter()
        .zip(&count)
        .map(|(c, n)| format!("{c} {n}"))
        .collect();
    println!(
        "wrote {} images ({} split, seeds {}-{}) to {}: boxes {}; {hidden} too hidden to label; \
         {empty} images without a box",
        args.images,
        args.split,
        args.seed,
        args.seed + args.images as u64 - 1,
        args.out.display(),
        per_class.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::IdMap;

    #[test]
    fn boxes_span_each_ids_pixels_and_count_them() {
        #[rustfmt::skip]
        let ids = IdMap { width: 4, height: 3, ids: vec![
            0, 1, 1, 0,
            0, 1, 0, 2,
            3, 0, 0, 2,
        ] };
        let b = visible_boxes(&ids.ids, ids.width);
        assert_eq!(b[&1], ([1, 0, 2, 1], 3));
        assert_eq!(b[&2], ([3, 1, 3, 2], 2));
        assert_eq!(b[&3], ([0, 2, 0, 2], 1));
        assert_eq!(b.len(), 3);
    }

    #[test]
    fn scaling_keeps_pixel_centres_and_the_field_of_view() {
        let cam = StereoCalibration::zed2_hd().left;
        let half = scaled(&cam, 640, 360, true);
        assert!((half.fx - cam.fx / 2.0).abs() < 1e-12);
        // The centre of pixel (0, 0) at full size is the top-left quarter of pixel (0, 0) at half.
        assert!((half.cx - ((cam.cx + 0.5) / 2.0 - 0.5)).abs() < 1e-12);
        assert_eq!(
            scaled(&cam, 640, 360, false).distortion,
            Distortion::default()
        );
    }

    #[test]
    fn a_sample_labels_the_visible_targets_of_its_crop_in_yolo_form() {
        let g = Generator::new(320, 180).unwrap();
        let s = g.sample(Crop::Camellia, 3).unwrap();
        assert!(!s.labels.is_empty(), "a camellia row shows fruit");
        let least = MIN_VISIBLE_SHARE * 320.0 * 180.0;
        for l in &s.labels {
            assert_eq!(l.class, 3);
            assert!(l.visible_px as f64 >= least);
            assert!(0.0 <= l.x1 && l.x1 < l.x2 && l.x2 <= 320.0);
            assert!(0.0 <= l.y1 && l.y1 < l.y2 && l.y2 <= 180.0);
        }
        assert!(s.ignored.iter().all(|l| (l.visible_px as f64) < least));
        let text = yolo_labels(&s);
        assert_eq!(text.lines().count(), s.labels.len());
        let first: Vec<f64> = text
            .lines()
            .next()
            .unwrap()
            .split(' ')
            .skip(1)
            .map(|v| v.parse().unwrap())
            .collect();
        let l = s.labels[0];
        assert!((first[0] - (l.x1 + l.x2) / 640.0).abs() < 1e-6);
        assert!((first[3] - (l.y2 - l.y1) / 180.0).abs() < 1e-6);
        // The same seed gives the same view.
        let again = g.sample(Crop::Camellia, 3).unwrap();
        assert_eq!(again.image, s.image);
        assert_eq!(again.labels, s.labels);
    }

    #[test]
    fn the_left_render_alone_is_the_pairs_left_image() {
        let g = Generator::new(160, 90).unwrap();
        let world = World::generate(&RowConfig::new(Crop::Tomato, 12, 5)).unwrap();
        let camera = Isometry3::from_parts(
            Translation3::new(0.08, 0.0, 0.46),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
                0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0,
            ))),
        );
        let pair = g.distorted.render(&world, &camera, 9);
        let (left, ids) = g.distorted.render_left(&world, &camera, 9);
        assert_eq!(left, pair.left);
        assert_eq!(ids, pair.left_ids);
        assert!(ids.ids.iter().any(|&i| i > 0), "the row is in view");
    }

    #[test]
    fn bad_crops_and_sizes_are_refused_by_name() {
        assert_eq!(parse_crops("all").unwrap().len(), 4);
        assert_eq!(parse_crops("Goji").unwrap(), vec![Crop::Goji]);
        assert!(
            parse_crops("maize")
                .unwrap_err()
                .to_string()
                .contains("maize")
        );
        assert!(
            Generator::new(8, 180)
                .unwrap_err()
                .to_string()
                .contains("8x180")
        );
    }
}
