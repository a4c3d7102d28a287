//! The live view of `harvester sim --view` against an independent client: the npm package
//! `@foxglove/ws-protocol` over `ws`, decoding with protobufjs from the advertised schemas
//! (`scripts/view_client/client.mjs`; `scripts/deps.d/view.sh` installs them). A client that
//! subscribes receives every target entity and the left images, and they decode; a client that
//! subscribes to everything and then stops reading changes no figure of the run.

mod recording;
mod stub;

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("harvester-view-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

const SIM: [&str; 7] = ["sim", "--crop", "tomato", "--targets", "3", "--seed", "7"];

/// The client script, its packages installed.
fn client_dir() -> PathBuf {
    let d = repo().join("scripts/view_client");
    assert!(
        d.join("node_modules/@foxglove/ws-protocol").exists(),
        "{}: packages not installed (bash scripts/deps.d/view.sh)",
        d.display()
    );
    d
}

/// A harvester run with its stderr read on a thread: the live view's address once it is printed,
/// and every line at the end.
struct Run {
    child: Child,
    url: mpsc::Receiver<String>,
    stderr: std::thread::JoinHandle<String>,
}

fn start(args: &[&str], log: &str) -> Run {
    let mut child = Command::new(stub::built("harvester"))
        .args(args)
        .current_dir(repo())
        .env("HARVESTER_LOG", log)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run harvester");
    let (tx, url) = mpsc::channel();
    let err = child.stderr.take().unwrap();
    let stderr = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            if let Some(at) = line.find("ws://") {
                let url: String = line[at..]
                    .chars()
                    .take_while(|c| !c.is_whitespace())
                    .collect();
                let _ = tx.send(url);
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    Run { child, url, stderr }
}

impl Run {
    fn url(&self) -> String {
        self.url
            .recv_timeout(Duration::from_secs(60))
            .expect("the live view's address on stderr")
    }

    /// Waits for the end: the exit status and stderr.
    fn end(mut self) -> (bool, String) {
        let ok = self.child.wait().unwrap().success();
        (ok, self.stderr.join().unwrap())
    }
}

/// The report without what depends on the host's timing: its wall time and the serial link's
/// retries.
fn figures(report: &Path) -> Value {
    let mut r: Value = serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap();
    let o = r.as_object_mut().unwrap();
    o.remove("wall_seconds");
    o.remove("arm_link");
    r
}

#[test]
fn a_foxglove_client_receives_every_target_and_the_left_images_during_a_sim_view_run() {
    let client = client_dir();
    let (rec, rep) = (dir().join("view.mcap"), dir().join("view.json"));
    let mut args = SIM.to_vec();
    args.extend(["--record", s(&rec), "--report", s(&rep)]);
    args.extend(["--view-bind", "127.0.0.1:0"]);
    let run = start(&args, "warn,control=info");
    let url = run.url();
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let out = Command::new("node")
        .arg(client.join("client.mjs"))
        .args(["read", &url, "/targets,/camera/left/image", "300"])
        .output()
        .expect("run node");
    let (ok, stderr) = run.end();
    assert!(ok, "{stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the client: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let of =
        |topic: &str| -> Vec<&Value> { lines.iter().filter(|l| l["topic"] == topic).collect() };

    // Every target entity the recording holds reached the client (it joined before the first),
    // each with its estimate, ellipsoid and true centre, in the base frame.
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&rep).unwrap()).unwrap();
    let measured = report["found"].as_u64().unwrap() + report["false_detections"].as_u64().unwrap();
    let targets = of("/targets");
    assert_eq!(targets.len() as u64, measured, "{stdout}");
    let py = recording::python_read(&rec, false);
    let entities = py["target_entities"].as_object().unwrap();
    for t in &targets {
        for e in t["entities"].as_array().unwrap() {
            assert_eq!(e["frame_id"], "base");
            assert_eq!(e["spheres"], 3, "{e}");
            assert!(
                entities.contains_key(e["id"].as_str().unwrap()),
                "{e} is not in the file"
            );
        }
    }
    // The left images are PNG (the client checked the signature), as many as the file's at most
    // (the view keeps no history: those before the client subscribed are only in the file).
    let images = of("/camera/left/image");
    assert!(!images.is_empty());
    assert!(images.len() as u64 <= recording::count(&py, "/camera/left/image"));
    assert!(images.iter().all(|i| i["format"] == "png"));
}

#[test]
fn a_viewer_that_stops_reading_changes_no_figure_of_the_run() {
    let client = client_dir();
    let (quiet, quiet_rec) = (dir().join("quiet.json"), dir().join("quiet.mcap"));
    let mut args = SIM.to_vec();
    args.extend(["--record", s(&quiet_rec), "--report", s(&quiet)]);
    let (ok, stderr) = start(&args, "warn").end();
    assert!(ok, "{stderr}");

    let (stalled, stalled_rec) = (dir().join("stalled.json"), dir().join("stalled.mcap"));
    let mut args = SIM.to_vec();
    args.extend(["--record", s(&stalled_rec), "--report", s(&stalled)]);
    args.extend(["--view-bind", "127.0.0.1:0"]);
    let run = start(&args, "warn,control=info,foxglove=info");
    let url = run.url();
    let mut viewer = Command::new("node")
        .arg(client.join("client.mjs"))
        .args(["stall", &url])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("run node");
    let mut said = String::new();
    BufReader::new(viewer.stdout.take().unwrap())
        .read_line(&mut said)
        .unwrap();
    assert!(said.starts_with("stalled 11"), "{said}");
    let (ok, stderr) = run.end();
    viewer.kill().unwrap();
    viewer.wait().unwrap();
    assert!(ok, "{stderr}");
    // The viewer did stall: the server had to drop its oldest messages.
    assert!(stderr.contains("outbox for client"), "{stderr}");
    assert_eq!(figures(&stalled), figures(&quiet));
    // And the recording is whole.
    let py = recording::python_read(&stalled_rec, false);
    recording::assert_decodes(&py);
    recording::assert_one_pair_a_capture(&py);
}
