//! `harvester disparity`: the dense disparity map of a rectified pair, by our semi-global matcher
//! ([`perception::sgbm`]) with OpenCV's recommended settings for the images' channels
//! (`P1 = 8 cn b^2`, `P2 = 32 cn b^2`, uniqueness 10 %, speckle 100 px / 2 px, left-right 1 px).
//! `--out` writes the map as PFM (float, `inf` where invalid) or 16-bit PNG (KITTI: `256 d`, 0
//! where invalid); `--json` prints one object with `width`, `height`, `valid_fraction` and
//! `seconds` (the matching alone, without reading or writing files).

use anyhow::bail;
use perception::sgbm::{Planes, Sgbm};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct DisparityArgs {
    /// Left image of a rectified pair (PNG or JPEG, grey or colour): the reference.
    #[arg(long)]
    pub left: PathBuf,
    /// Right image of the pair, the same size.
    #[arg(long)]
    pub right: PathBuf,
    /// Disparities searched: 0 .. D-1 px.
    #[arg(long)]
    pub max_disp: usize,
    /// Side of the matching block, odd, 1 to 15.
    #[arg(long, default_value_t = 5)]
    pub block: usize,
    /// Write the map here: FILE.pfm or FILE.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: DisparityArgs) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        let ext = out
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("pfm") => {}
            Some("png") if args.max_disp <= 256 => {}
            Some("png") => bail!(
                "--out {}: a 16-bit PNG holds disparities below 256 px and --max-disp is {}; use .pfm",
                out.display(),
                args.max_disp
            ),
            _ => bail!("--out {}: the file must end in .pfm or .png", out.display()),
        }
    }
    if args.block.is_multiple_of(2) || args.block > 15 {
        bail!("--block {}: must be odd, 1 to 15", args.block);
    }
    let left = Planes::open(&args.left)?;
    let right = Planes::open(&args.right)?;
    if (left.width(), left.height()) != (right.width(), right.height()) {
        bail!(
            "--left {} is {}x{} but --right {} is {}x{}: a rectified pair has one size",
            args.left.display(),
            left.width(),
            left.height(),
            args.right.display(),
            right.width(),
            right.height()
        );
    }
    if left.channels() != right.channels() {
        bail!(
            "--left {} has {} channel(s) but --right {} has {}",
            args.left.display(),
            left.channels(),
            args.right.display(),
            right.channels()
        );
    }
    if args.max_disp == 0 || args.max_disp >= left.width() {
        bail!(
            "--max-disp {}: must be 1 to {} (below the image width)",
            args.max_disp,
            left.width() - 1
        );
    }
    let sgbm = Sgbm::new(args.max_disp, args.block, left.channels());
    let start = Instant::now();
    let disp = sgbm.compute(&left, &right)?;
    let seconds = start.elapsed().as_secs_f64();
    if let Some(out) = &args.out {
        disp.write(out)?;
    }
    if args.json {
        let obj = serde_json::json!({
            "width": disp.width(),
            "height": disp.height(),
            "valid_fraction": disp.valid_fraction(),
            "seconds": seconds,
            "max_disp": args.max_disp,
            "block": args.block,
            "out": args.out.as_ref().map(|p| p.display().to_string()),
        });
        println!("{obj}");
    } else {
        println!(
            "disparity {}x{}, {} disparities, block {}: {:.1} % valid, {:.3} s",
            disp.width(),
            disp.height(),
            args.max_disp,
            args.block,
            100.0 * disp.valid_fraction(),
            seconds
        );
    }
    Ok(())
}
