//! `harvester bench localize`: every localisation method on the same renders of the virtual row,
//! scored against ground truth.
//!
//! Scenes: rows of one crop (ZED2 HD geometry, sensor noise, sun and shade alternating; the nominal
//! or the shifted domain, `--domain`), seen from the
//! scan view 0.4-0.6 m from the targets; leaves hide parts of them. Boxes come from the renderer's
//! ground-truth id maps, rectified with the same maps as the images (nearest sample), in both images,
//! optionally perturbed edge by edge with seeded Gaussian noise of `--box-noise` pixels like a real
//! detector's. Targets whose visible area is under 40 % of their disc (more than 60 % hidden), whose
//! box touches the image border or whose centre is outside 400-600 mm are not scored.
//!
//! Errors are 3D distances in the (left) camera frame. The sigma check takes the reported covariance
//! along the error's own direction: an error e is within 2 sigma when |e| <= 2 sqrt(u^T C u), u = e/|e|
//! (for depth-dominated errors this is the 1D two-sigma test, 95.4 % for a calibrated sigma).

use anyhow::{Context, bail};
use drivers::camera::StereoCalibration;
use drivers::crop::Crop;
use firmware_stub::dataset::visible_boxes;
use firmware_stub::render::{IdMap, RenderOptions, StereoRenderer};
use firmware_stub::world::{Domain, Light, RowConfig, World};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use perception::Rectification;
use perception::localize::RectifiedPair;
use perception::locate::cloud::DenseSource;
use perception::locate::{self, BoxPx, Detection, Detections};
use perception::stereo_model::StereoModel;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct BenchLocalizeArgs {
    /// tomato | sugarcane | goji | camellia (default: all four).
    #[arg(long)]
    pub crop: Option<String>,
    /// Scenes a crop.
    #[arg(long, default_value_t = 10)]
    pub scenes: usize,
    /// Seed of the first scene (scene k uses seed + k).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Gaussian noise on each box edge, pixels.
    #[arg(long, default_value_t = 0.0)]
    pub box_noise: f64,
    /// Comma-separated methods (default: all).
    #[arg(long)]
    pub methods: Option<String>,
    /// A learned stereo model (ONNX, the contract of `harvester locate --stereo-model`) for the
    /// disparity map of dense and sphere-fit, in place of SGBM.
    #[arg(long)]
    pub stereo_model: Option<std::path::PathBuf>,
    /// nominal | shifted: rows of today, or shapes, colours, light and camera beyond them
    /// (`firmware_stub::world`'s module doc).
    #[arg(long, value_enum, default_value_t = Domain::Nominal)]
    pub domain: Domain,
    /// Run each method this many times on each scene and count the fastest run's time (the
    /// figures are the first run's; the methods are deterministic): a time per target that a
    /// shared or throttled machine disturbs less.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Print one JSON object keyed by crop, then method.
    #[arg(long)]
    pub json: bool,
}

/// Depth bands of the report, millimetres.
const BANDS: [(f64, f64); 3] = [(400.0, 466.7), (466.7, 533.3), (533.3, 600.0)];
/// Least visible share of a target's disc for it to be scored.
const MIN_VISIBLE: f64 = 0.4;
const TARGETS_PER_SCENE: usize = 12;

/// A scored target of one scene: its true centre (left camera frame) and its boxes.
pub struct Truth {
    pub centre_cam: nalgebra::Point3<f64>,
    pub left: Detection,
    pub right: Option<Detection>,
}

#[derive(Serialize, Default, Debug)]
pub struct MethodReport {
    pub targets: usize,
    pub failures: usize,
    pub mean_mm: Option<f64>,
    pub median_mm: Option<f64>,
    pub p95_mm: Option<f64>,
    pub max_mm: Option<f64>,
    /// Mean error by depth band ("400-467" ...), mm.
    pub by_depth_mm: BTreeMap<String, Option<f64>>,
    /// Share of errors within two reported sigmas along the error's direction.
    pub within_2_sigma: Option<f64>,
    pub ms_per_target: f64,
}

fn camera_looking_forward(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The id map seen through the rectification: each rectified pixel takes its source's nearest id.
fn rectify_ids(ids: &IdMap, positions: &[[f32; 2]]) -> Vec<u32> {
    positions
        .iter()
        .map(|&[x, y]| {
            let (x, y) = (x.round(), y.round());
            if x < 0.0 || y < 0.0 || x >= ids.width as f32 || y >= ids.height as f32 {
                0
            } else {
                ids.get(x as u32, y as u32)
            }
        })
        .collect()
}

/// Box and pixel count of each id in a rectified id map.
fn noisy_box(b: [u32; 4], noise: &mut impl FnMut() -> f64) -> BoxPx {
    BoxPx {
        x1: b[0] as f64 - 0.5 + noise(),
        y1: b[1] as f64 - 0.5 + noise(),
        x2: b[2] as f64 + 0.5 + noise(),
        y2: b[3] as f64 + 0.5 + noise(),
    }
}

fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let k = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    Some(sorted[k])
}

/// One rendered, rectified scene with its scored targets and their boxes.
pub struct Scene {
    pub left: image::RgbImage,
    pub right: image::RgbImage,
    pub truths: Vec<Truth>,
}

/// Renders the row of `crop` with `seed` from the scan view, rectifies it and derives the boxes of
/// the targets that are scored (see the module doc), with `box_noise` pixels of edge noise.
#[allow(clippy::too_many_arguments)]
pub fn render_scene(
    crop: Crop,
    seed: u64,
    light: Light,
    domain: Domain,
    box_noise: f64,
    cal: &StereoCalibration,
    rect: &Rectification,
    camera: &Isometry3<f64>,
) -> anyhow::Result<Scene> {
    let pos_l = rect.sample_positions(false);
    let pos_r = rect.sample_positions(true);
    let mut row = RowConfig::new(crop, TARGETS_PER_SCENE, seed);
    row.light = light;
    row.domain = domain;
    let world = World::generate(&row).with_context(|| format!("{crop} scene seed {seed}"))?;
    let renderer = StereoRenderer::new(
        cal.clone(),
        RenderOptions {
            seed,
            ..RenderOptions::default()
        },
    );
    let frame = renderer.render(&world, camera, 1);
    let (left, right) = rect.rectify_pair(&frame.left, &frame.right);
    let ids_l = visible_boxes(&rectify_ids(&frame.left_ids, &pos_l), rect.width);
    let ids_r = visible_boxes(&rectify_ids(&frame.right_ids, &pos_r), rect.width);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xb0c5);
    // Box-Muller: one Gaussian draw of sigma `box_noise` per call.
    let mut noise = || {
        let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        box_noise * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let mut truths = Vec::new();
    for t in world.targets() {
        let centre_cam = camera.inverse() * t.centre;
        let Some(&(bl, area)) = ids_l.get(&(t.id as u32 + 1)) else {
            continue;
        };
        let disc = std::f64::consts::PI * (rect.f * t.radius / centre_cam.z).powi(2);
        let inside = bl[0] > 0 && bl[1] > 0 && bl[2] + 1 < rect.width && bl[3] + 1 < rect.height;
        let depth_mm = centre_cam.z * 1e3;
        if !inside || (area as f64) < MIN_VISIBLE * disc || !(400.0..=600.0).contains(&depth_mm) {
            continue;
        }
        let mut det = |b: [u32; 4]| Detection {
            bbox: noisy_box(b, &mut noise),
            class: crop,
            score: 1.0,
            mask: None,
        };
        let left = det(bl);
        let right = ids_r.get(&(t.id as u32 + 1)).map(|&(br, _)| det(br));
        truths.push(Truth {
            centre_cam,
            left,
            right,
        });
    }
    Ok(Scene {
        left,
        right,
        truths,
    })
}

/// The scan view of the benchmark: the left camera 0.46 m up, looking along base +x at the row.
pub fn scan_camera() -> Isometry3<f64> {
    camera_looking_forward(0.08, 0.0, 0.46)
}

/// Runs the benchmark of one crop and returns the report keyed by method.
pub fn bench_crop(
    crop: Crop,
    args: &BenchLocalizeArgs,
    methods: &[Box<dyn locate::Localizer>],
) -> anyhow::Result<BTreeMap<String, MethodReport>> {
    let cal = StereoCalibration::zed2_hd();
    let rect = Rectification::new(&cal);
    let camera = scan_camera();
    let mut errors: Vec<Vec<(f64, f64, bool)>> = vec![Vec::new(); methods.len()];
    let mut failures = vec![0usize; methods.len()];
    let mut seconds = vec![0.0f64; methods.len()];
    let mut scored = 0usize;
    for k in 0..args.scenes {
        let seed = args.seed + k as u64;
        let light = if k % 2 == 0 { Light::Sun } else { Light::Shade };
        let scene = render_scene(
            crop,
            seed,
            light,
            args.domain,
            args.box_noise,
            &cal,
            &rect,
            &camera,
        )?;
        let (l, r, truths) = (scene.left, scene.right, scene.truths);
        scored += truths.len();
        let left: Vec<Detection> = truths.iter().map(|t| t.left.clone()).collect();
        let right: Vec<Detection> = truths.iter().filter_map(|t| t.right.clone()).collect();
        let dets = Detections {
            left: &left,
            right: Some(&right),
        };
        let pair = RectifiedPair {
            rectification: &rect,
            left: &l,
            right: &r,
        };
        for (m, method) in methods.iter().enumerate() {
            let t0 = Instant::now();
            let results = method.locate(&pair, &dets);
            let mut fastest = t0.elapsed().as_secs_f64();
            for _ in 1..args.repeat {
                let t0 = Instant::now();
                std::hint::black_box(method.locate(&pair, &dets));
                fastest = fastest.min(t0.elapsed().as_secs_f64());
            }
            seconds[m] += fastest;
            for (truth, res) in truths.iter().zip(results) {
                match res {
                    Ok(target) => {
                        let e = target.centre - truth.centre_cam;
                        let err = e.norm();
                        let u = if err > 0.0 { e / err } else { e };
                        let sigma = (u.transpose() * target.covariance * u)[(0, 0)].sqrt();
                        errors[m].push((err * 1e3, truth.centre_cam.z * 1e3, err <= 2.0 * sigma));
                    }
                    Err(_) => failures[m] += 1,
                }
            }
        }
    }
    let mut out = BTreeMap::new();
    for (m, method) in methods.iter().enumerate() {
        let mut e: Vec<f64> = errors[m].iter().map(|x| x.0).collect();
        e.sort_by(f64::total_cmp);
        let n = e.len();
        let by_depth_mm = BANDS
            .iter()
            .map(|&(lo, hi)| {
                let v: Vec<f64> = errors[m]
                    .iter()
                    .filter(|x| x.1 >= lo && x.1 < hi)
                    .map(|x| x.0)
                    .collect();
                (
                    format!("{lo:.0}-{hi:.0}"),
                    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64),
                )
            })
            .collect();
        out.insert(
            method.name().to_string(),
            MethodReport {
                targets: scored,
                failures: failures[m],
                mean_mm: (n > 0).then(|| e.iter().sum::<f64>() / n as f64),
                median_mm: percentile(&e, 0.5),
                p95_mm: percentile(&e, 0.95),
                max_mm: e.last().copied(),
                by_depth_mm,
                within_2_sigma: (n > 0)
                    .then(|| errors[m].iter().filter(|x| x.2).count() as f64 / n as f64),
                ms_per_target: if scored > 0 {
                    seconds[m] * 1e3 / scored as f64
                } else {
                    0.0
                },
            },
        );
    }
    Ok(out)
}

pub fn run(args: BenchLocalizeArgs) -> anyhow::Result<()> {
    if args.scenes == 0 {
        bail!("--scenes 0: expected at least one scene");
    }
    if args.repeat == 0 {
        bail!("--repeat 0: expected at least one run");
    }
    if !(args.box_noise.is_finite() && args.box_noise >= 0.0) {
        bail!("--box-noise {}: expected pixels >= 0", args.box_noise);
    }
    let crops: Vec<Crop> = match &args.crop {
        Some(c) => vec![
            c.parse::<Crop>()
                .map_err(|e| anyhow::anyhow!("--crop: {e}"))?,
        ],
        None => Crop::ALL.to_vec(),
    };
    let names: Vec<String> = match &args.methods {
        Some(m) => m.split(',').map(|s| s.trim().to_string()).collect(),
        None => locate::METHODS.iter().map(|s| s.to_string()).collect(),
    };
    let source = match &args.stereo_model {
        Some(path) => DenseSource::Model(Arc::new(StereoModel::load(path)?)),
        None => DenseSource::Sgbm,
    };
    let methods = names
        .iter()
        .map(|n| {
            locate::method_with(n, &source).ok_or_else(|| {
                anyhow::anyhow!(
                    "--methods: unknown method {n:?} (expected one of: {})",
                    locate::METHODS.join(", ")
                )
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut all = BTreeMap::new();
    for crop in crops {
        let report = bench_crop(crop, &args, &methods)?;
        if !args.json {
            print!("{}", table(crop, &report));
        }
        all.insert(crop.name().to_string(), report);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    }
    Ok(())
}

fn table(crop: Crop, report: &BTreeMap<String, MethodReport>) -> String {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
    let mut s = format!(
        "{crop}: {:<16} {:>7} {:>5} {:>7} {:>7} {:>7} {:>7} {:>22} {:>6} {:>8}\n",
        "method",
        "targets",
        "fail",
        "mean",
        "median",
        "p95",
        "max",
        "mean by depth band",
        "2sig",
        "ms/tgt"
    );
    for (name, r) in report {
        let bands: Vec<String> = r.by_depth_mm.values().map(|v| f(*v)).collect();
        s += &format!(
            "{:>w$}  {:<16} {:>7} {:>5} {:>7} {:>7} {:>7} {:>7} {:>22} {:>6} {:>8.3}\n",
            "",
            name,
            r.targets,
            r.failures,
            f(r.mean_mm),
            f(r.median_mm),
            f(r.p95_mm),
            f(r.max_mm),
            bands.join(" / "),
            r.within_2_sigma
                .map_or("-".into(), |x| format!("{:.0}%", x * 100.0)),
            r.ms_per_target,
            w = crop.name().len()
        );
    }
    s
}
