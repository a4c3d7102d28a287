//! `firmware_stub`: the emulated hardware as a process.
//!
//! `firmware_stub render` writes a stereo pair of the virtual row and its ground truth, the input every
//! perception test and benchmark starts from.

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use drivers::camera::StereoCalibration;
use drivers::crop::Crop;
use firmware_stub::render::{RenderOptions, StereoRenderer};
use firmware_stub::world::{Domain, Light, RowConfig, World};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "firmware_stub",
    version,
    about = "The harvester's hardware, emulated"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Render a stereo pair of the virtual row from a camera looking along base +x.
    Render {
        #[arg(long, default_value = "tomato")]
        crop: String,
        #[arg(long, default_value_t = 12)]
        targets: usize,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Shade instead of sun.
        #[arg(long)]
        shade: bool,
        /// nominal | shifted (the world module's doc).
        #[arg(long, value_enum, default_value_t = Domain::Nominal)]
        domain: Domain,
        /// Camera position in the base frame, mm.
        #[arg(long, num_args = 3, default_values_t = [80.0, 0.0, 460.0])]
        camera_mm: Vec<f64>,
        /// Output folder: left.png, right.png, truth.json.
        #[arg(long)]
        out: PathBuf,
    },
    /// Serve the arm controller's serial protocol on a pty or device until killed.
    Arm(firmware_stub::controller::ArmServeArgs),
    /// CiA 402 servo drives on an emulated CAN bus behind slcan adapters on ptys, until killed.
    CanDrives(firmware_stub::can_drives::CanDrivesArgs),
    /// Serve an emulated GigE Vision camera until killed.
    GigeCamera(firmware_stub::gige::GigeCameraArgs),
    /// Be the far end of a whole robot cell: the arm controller on a pty, two GigE cameras that
    /// render the row from the arm's pose at each trigger, the tool, and a referee of every motion.
    Cell(firmware_stub::cell::CellArgs),
    /// Write a labelled detection data set (left renders, YOLO labels, data.yaml) of the virtual row.
    Dataset(firmware_stub::dataset::DatasetArgs),
    /// Serve an emulated ZED 2 (video node, sensor MCU, sysfs) to programs run with the printed
    /// LD_PRELOAD environment, until killed.
    Zed2(firmware_stub::zed2::Zed2Args),
}

fn looking_forward(p: &[f64]) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        Translation3::new(p[0] * 1e-3, p[1] * 1e-3, p[2] * 1e-3),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Cmd::Arm(args) => firmware_stub::controller::serve(args),
        Cmd::GigeCamera(args) => firmware_stub::gige::serve(args),
        Cmd::CanDrives(args) => firmware_stub::can_drives::serve(args),
        Cmd::Dataset(args) => firmware_stub::dataset::run(args),
        Cmd::Cell(args) => firmware_stub::cell::run(args),
        Cmd::Zed2(args) => firmware_stub::zed2::run(args),
        Cmd::Render {
            crop,
            targets,
            seed,
            shade,
            domain,
            camera_mm,
            out,
        } => {
            let crop: Crop = crop.parse()?;
            if !camera_mm.iter().all(|v| v.is_finite()) {
                bail!("--camera-mm {camera_mm:?}: must be finite");
            }
            let mut cfg = RowConfig::new(crop, targets, seed);
            cfg.domain = domain;
            if shade {
                cfg.light = Light::Shade;
            }
            let world = World::generate(&cfg)?;
            let cal = StereoCalibration::zed2_hd();
            let renderer = StereoRenderer::new(cal, RenderOptions::default());
            let r = renderer.render(&world, &looking_forward(&camera_mm), seed);
            std::fs::create_dir_all(&out).with_context(|| format!("{}", out.display()))?;
            r.left.save(out.join("left.png"))?;
            r.right.save(out.join("right.png"))?;
            let mut doc = firmware_stub::truth::document(&world, seed);
            doc["camera_mm"] = serde_json::json!(camera_mm);
            std::fs::write(out.join("truth.json"), serde_json::to_string_pretty(&doc)?)?;
            println!("wrote {}", out.display());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
