//! `harvester replay FILE.mcap [--method M] [--model FILE] [--json]`.

use crate::replay::{self, Replay, ReplayOptions};
use std::fmt::Write;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A recording of `harvester sim` or `harvester run`.
    pub file: PathBuf,
    /// Locate the detector's boxes by this method instead of the recorded run's.
    #[arg(long)]
    pub method: Option<String>,
    /// The detector's ONNX model (default: the recorded run's).
    #[arg(long)]
    pub model: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let opts = ReplayOptions {
        method: args.method,
        model: args.model,
    };
    let r = replay::run(&args.file, &opts)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", table(&r));
    }
    Ok(())
}

fn mm(v: Option<[f64; 3]>) -> String {
    v.map_or_else(
        || "-".to_string(),
        |[x, y, z]| format!("{x:9.3} {y:9.3} {z:9.3}"),
    )
}

fn table(r: &Replay) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: {} captures of {}; recorded by {}, replayed by {}",
        r.file,
        r.captures.len(),
        r.crop,
        r.recorded_localizer,
        r.localizer
    );
    let _ = writeln!(
        out,
        "{:>7} {:>9} {:>29} {:>29} {:>12}",
        "capture", "at s", "recorded mm (camera)", "replayed mm (camera)", "diff mm"
    );
    for c in &r.captures {
        for t in &c.targets {
            let diff = t
                .difference_mm
                .map_or_else(|| "-".to_string(), |d| format!("{d:.3e}"));
            let _ = writeln!(
                out,
                "{:>7} {:>9.3} {:>29} {:>29} {diff:>12}",
                c.capture,
                c.at_s,
                mm(t.recorded_mm),
                mm(t.replayed_mm)
            );
        }
        for (who, e) in [
            ("recorded", &c.recorded_error),
            ("replayed", &c.replayed_error),
        ] {
            if let Some(e) = e {
                let _ = writeln!(out, "{:>7} {who}: {e}", c.capture);
            }
        }
    }
    let _ = writeln!(
        out,
        "paired {}, max difference {} mm; only recorded {}, only replayed {}",
        r.paired,
        r.max_difference_mm
            .map_or_else(|| "-".to_string(), |d| format!("{d:.3e}")),
        r.only_recorded,
        r.only_replayed
    );
    out
}
