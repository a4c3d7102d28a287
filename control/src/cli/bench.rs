//! `harvester bench`: measurements on renders of the virtual row with ground truth.

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub command: BenchCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum BenchCmd {
    /// Every localisation method on the same scenes: 3D error against ground truth, by depth band,
    /// failures, sigma calibration and time a target.
    Localize(crate::bench_localize::BenchLocalizeArgs),
    /// The detector on held-out renders: mAP50, mAP50-95, precision, recall, time of each stage.
    Detect(crate::bench_detect::BenchDetectArgs),
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.command {
        BenchCmd::Localize(a) => crate::bench_localize::run(a),
        BenchCmd::Detect(a) => crate::bench_detect::run(a),
    }
}
