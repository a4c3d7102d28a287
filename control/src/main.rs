//! `harvester`: see `harvester --help`.

use clap::Parser;
use clap::error::ErrorKind;
use control::cli::{Cli, run};
use std::process::ExitCode;

fn main() -> ExitCode {
    // A reader that goes away (`harvester ... | head`) ends the process quietly, as it does any Unix
    // tool, instead of making every print panic on EPIPE.
    // SAFETY: restoring the default disposition of one signal before any other thread exists.
    unsafe {
        let _ = nix::sys::signal::signal(
            nix::sys::signal::Signal::SIGPIPE,
            nix::sys::signal::SigHandler::SigDfl,
        );
    }
    init_log();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            let _ = e.print();
            return ExitCode::from(2);
        }
        Err(e) => {
            // One line: clap's first, without the usage block.
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: bad arguments"));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(status) => ExitCode::from(status),
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::from(1)
        }
    }
}

/// Diagnostics on stderr: `HARVESTER_LOG` is an `EnvFilter` directive (e.g. `control=trace` shows
/// every message the recording writes, `foxglove=info` the live view's server); by default
/// warnings, and the controller's own notices (where the live view listens, what it served).
fn init_log() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("HARVESTER_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,control=info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .without_time()
        .with_target(false)
        .try_init();
}
