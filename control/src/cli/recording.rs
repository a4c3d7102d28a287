//! `harvester recording check FILE [--repair OUT]` and `harvester recording summary FILE`.

use crate::recording::read;
use crate::recording::summary::Summary;
use std::fmt::Write;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RecordingArgs {
    #[command(subcommand)]
    pub command: RecordingCmd,
}

#[derive(clap::Subcommand, Debug)]
pub enum RecordingCmd {
    /// What a recording holds (topics, counts, time range), complete or cut short by a killed
    /// writer; exit 1 if it is not complete, unless --repair writes a complete copy.
    Check {
        file: PathBuf,
        /// Write what could be read as a complete recording here.
        #[arg(long, value_name = "OUT")]
        repair: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The run at a glance, from the recording alone: targets, picks, errors, cycle times,
    /// refusals.
    Summary {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

fn seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

pub fn run(args: RecordingArgs) -> anyhow::Result<u8> {
    match args.command {
        RecordingCmd::Check { file, repair, json } => {
            let contents = read::scan(&file)?;
            let topics = contents.topics();
            if json {
                let value = serde_json::json!({
                    "file": file.display().to_string(),
                    "complete": contents.is_complete(),
                    "damage": contents.damage,
                    "messages": contents.messages.len(),
                    "time_range_s": contents.time_range().map(|(a, b)| [seconds(a), seconds(b)]),
                    "attachments": contents.attachments.iter().map(|a| &a.name).collect::<Vec<_>>(),
                    "metadata": contents.metadata.iter().map(|m| &m.name).collect::<Vec<_>>(),
                    "topics": topics.iter().map(|t| serde_json::json!({
                        "topic": t.topic, "schema": t.schema, "messages": t.messages,
                        "first_s": (t.messages > 0).then(|| seconds(t.first_ns)),
                        "last_s": (t.messages > 0).then(|| seconds(t.last_ns)),
                    })).collect::<Vec<_>>(),
                });
                println!("{}", serde_json::to_string_pretty(&value)?);
            } else {
                print!("{}", check_table(&file, &contents, &topics));
            }
            if let Some(out) = repair {
                let bytes = read::repair(&contents, &out)?;
                eprintln!(
                    "repaired: {} ({} messages, {bytes} bytes)",
                    out.display(),
                    contents.messages.len()
                );
                return Ok(0);
            }
            match &contents.damage {
                None => Ok(0),
                Some(d) => anyhow::bail!(
                    "{}: {d} (--repair OUT writes a complete copy)",
                    file.display()
                ),
            }
        }
        RecordingCmd::Summary { file, json } => {
            let contents = read::scan(&file)?;
            let s = Summary::of(&contents);
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                print!("{}", summary_table(&file, &s));
            }
            Ok(0)
        }
    }
}

fn check_table(file: &std::path::Path, c: &read::Contents, topics: &[read::TopicStats]) -> String {
    let mut out = String::new();
    let state = c.damage.as_deref().unwrap_or("complete");
    let _ = writeln!(out, "{}: {state}", file.display());
    let _ = writeln!(
        out,
        "{:<28} {:<28} {:>8} {:>10} {:>10}",
        "topic", "schema", "messages", "first s", "last s"
    );
    for t in topics {
        let (a, b) = if t.messages > 0 {
            (
                format!("{:.3}", seconds(t.first_ns)),
                format!("{:.3}", seconds(t.last_ns)),
            )
        } else {
            ("-".into(), "-".into())
        };
        let _ = writeln!(
            out,
            "{:<28} {:<28} {:>8} {a:>10} {b:>10}",
            t.topic, t.schema, t.messages
        );
    }
    if let Some((a, b)) = c.time_range() {
        let _ = writeln!(
            out,
            "{} messages, {:.3} s to {:.3} s",
            c.messages.len(),
            seconds(a),
            seconds(b)
        );
    }
    let names = |v: Vec<&String>| v.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ");
    let _ = writeln!(
        out,
        "attachments: {}",
        names(c.attachments.iter().map(|a| &a.name).collect())
    );
    let _ = writeln!(
        out,
        "metadata: {}",
        names(c.metadata.iter().map(|m| &m.name).collect())
    );
    out
}

fn summary_table(file: &std::path::Path, s: &Summary) -> String {
    let mut out = String::new();
    let opt = |v: &Option<String>| v.clone().unwrap_or_else(|| "?".into());
    let _ = writeln!(
        out,
        "{}: {}, harvester {}, {:.1} s on its clock{}",
        file.display(),
        opt(&s.crop),
        opt(&s.mode),
        s.seconds,
        s.damage
            .as_ref()
            .map_or(String::new(), |d| format!(" ({d})"))
    );
    let _ = writeln!(
        out,
        "targets {}: picked {}, missed {}, skipped {}; captures {}",
        s.targets, s.picked, s.missed, s.skipped, s.captures
    );
    if let (Some(mean), Some(max)) = (s.cycle_s_mean, s.cycle_s_max) {
        let _ = writeln!(out, "cycle: mean {mean:.2} s, max {max:.2} s");
    }
    let _ = writeln!(
        out,
        "supervisor: {} refusals and skips, {} faults and stops",
        s.refusals, s.errors
    );
    for line in &s.supervisor {
        let _ = writeln!(out, "  {line}");
    }
    let _ = writeln!(out, "ended: {}", opt(&s.ended));
    out
}
