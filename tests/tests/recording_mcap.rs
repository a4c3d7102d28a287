//! Recordings of `harvester sim` read back by an independent reader: the Python `mcap` reader with
//! `mcap-protobuf-support` and Foxglove's `foxglove-schemas-protobuf` wheel
//! (`scripts/read_recording.py`; `scripts/deps.d/mcap.sh` installs them). Every message of every
//! topic decodes, the counts match the run's report, log times are monotonic per topic; a run
//! killed with SIGKILL leaves a file that `harvester recording check --repair` makes whole, with
//! every message handed to its writer more than a second before the kill; `harvester replay` gives the recorded targets again; bad
//! input is one line and exit 1.

mod recording;
mod stub;

use recording::{assert_decodes, assert_one_pair_a_capture, count, python_read};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn harvester_binary() -> PathBuf {
    stub::built("harvester")
}

fn harvester(args: &[&str]) -> Output {
    Command::new(harvester_binary())
        .args(args)
        .current_dir(repo())
        .output()
        .expect("run harvester")
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("harvester-recording-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

const SIM: [&str; 7] = ["sim", "--crop", "tomato", "--targets", "3", "--seed", "5"];

#[test]
fn a_sim_recording_decodes_in_python_and_its_counts_match_the_report() {
    let (rec, rep) = (dir().join("sim.mcap"), dir().join("sim.json"));
    let mut args = SIM.to_vec();
    args.extend(["--record", s(&rec), "--report", s(&rep)]);
    let out = harvester(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&rep).unwrap()).unwrap();
    let py = python_read(&rec, false);
    assert_decodes(&py);
    let channels: Vec<&str> = py["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    for topic in [
        "/camera/left/image",
        "/camera/right/image",
        "/camera/left/calibration",
        "/detections",
        "/perception",
        "/targets",
        "/tf",
        "/arm/joints",
        "/arm/tcp",
        "/log",
    ] {
        assert!(count(&py, topic) > 0, "{topic}: no messages");
        assert!(channels.contains(&topic), "{topic}: no channel");
    }
    assert!(channels.contains(&"/supervisor"));
    assert_one_pair_a_capture(&py);
    assert_eq!(py["image_sizes"], serde_json::json!([[1280, 720]]));
    // One target entity a target the run measured: the report's found and false detections.
    let entities = py["target_entities"].as_object().unwrap();
    let measured = report["found"].as_u64().unwrap() + report["false_detections"].as_u64().unwrap();
    assert_eq!(entities.len() as u64, measured, "{entities:?}");
    let picked = entities
        .values()
        .filter(|e| e["outcome"] == "picked")
        .count();
    assert_eq!(picked as u64, report["picked"].as_u64().unwrap());
    // The estimate, its ellipsoid and (in sim) the true centre.
    assert!(entities.values().all(|e| e["spheres"] == 3), "{entities:?}");
    // The report as metadata, the same as the file; the configuration, model and calibration.
    let meta: Value =
        serde_json::from_str(py["metadata"]["report"]["json"].as_str().unwrap()).unwrap();
    assert_eq!(meta, report);
    assert_eq!(py["metadata"]["run"]["seed"], "5");
    assert_eq!(
        py["attachments"],
        serde_json::json!(["arm_model.toml", "calibration.json", "config.toml"])
    );

    // The same method gives the recorded targets again; another one shows its differences.
    let out = harvester(&["replay", s(&rec), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let same: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(same["paired"].as_u64().unwrap() > 0);
    assert!(
        same["max_difference_mm"].as_f64().unwrap() < 1e-6,
        "{}",
        same["max_difference_mm"]
    );
    assert_eq!(
        (&same["only_recorded"], &same["only_replayed"]),
        (&0.into(), &0.into())
    );
    let again = harvester(&["replay", s(&rec), "--json"]);
    assert_eq!(
        again.stdout, out.stdout,
        "the same file and options, the same output"
    );
    let out = harvester(&["replay", s(&rec), "--method", "census", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let other: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(other["localizer"], "detector virtual_row.onnx + census");
    assert!(
        other["max_difference_mm"].as_f64().unwrap() > 1e-3,
        "{other}"
    );

    // The summary from the file alone agrees with the report.
    let out = harvester(&["recording", "summary", s(&rec), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["picked"], report["picked"]);
    assert_eq!(summary["targets"].as_u64().unwrap(), measured);
    assert_eq!(summary["ended"], report["ended"]);
}

/// Each topic's messages as (log time, data digest), in order, and the (topic, sequence) of every
/// message.
type Digests = (
    BTreeMap<String, Vec<(u64, String)>>,
    BTreeSet<(String, u64)>,
);

fn digests(py: &Value) -> Digests {
    let mut by_topic: BTreeMap<String, Vec<(u64, String)>> = BTreeMap::new();
    let mut present = BTreeSet::new();
    for d in py["digests"].as_array().unwrap() {
        let topic = d[0].as_str().unwrap().to_string();
        by_topic
            .entry(topic.clone())
            .or_default()
            .push((d[1].as_u64().unwrap(), d[2].as_str().unwrap().to_string()));
        present.insert((topic, d[4].as_u64().unwrap()));
    }
    (by_topic, present)
}

/// A message the recording's writer said it was handed (`HARVESTER_LOG=control=trace`), and when
/// that line reached this test.
struct HandedOver {
    at: Instant,
    topic: String,
    sequence: u64,
}

/// The value of `key=` in a log line (quoted or not).
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let at = line.find(&format!(" {key}="))? + key.len() + 2;
    let rest = &line[at..];
    let value = rest.split(' ').next()?;
    Some(value.trim_matches('"'))
}

/// Reads the writer's trace lines on a thread, each stamped when it arrives.
fn handed_over(err: std::process::ChildStderr) -> std::thread::JoinHandle<Vec<HandedOver>> {
    std::thread::spawn(move || {
        let mut seen = Vec::new();
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            let at = Instant::now();
            if !line.contains("handed to the writer") {
                continue;
            }
            let topic = field(&line, "topic").expect("topic=").to_string();
            let sequence = field(&line, "sequence")
                .expect("sequence=")
                .parse()
                .unwrap();
            seen.push(HandedOver {
                at,
                topic,
                sequence,
            });
        }
        seen
    })
}

/// `kill -9` at ten seeded moments of a sim run. The harvester says (at trace level) each message
/// it hands to the file's writer; every message handed over more than one second before the kill
/// is in the repaired file, which passes the Python reader. The run is deterministic, so each
/// killed run's messages are also a prefix, topic by topic, of a complete run's (same seed, same
/// bytes but for the publish times).
#[test]
fn a_run_killed_at_random_moments_keeps_every_message_older_than_a_second() {
    let sim = ["--targets", "2", "--seed", "9", "--no-detector"];
    let base = ["sim", "--crop", "tomato"];
    let full = dir().join("full.mcap");
    let _ = std::fs::remove_file(&full);
    let mut args = base.to_vec();
    args.extend(sim);
    args.extend(["--record", s(&full)]);
    // The complete run, and when its recording began (the kills fall after that).
    let started = Instant::now();
    let mut child = Command::new(harvester_binary())
        .args(&args)
        .current_dir(repo())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut begun = None;
    let status = loop {
        if begun.is_none() && full.exists() {
            begun = Some(started.elapsed().as_secs_f64());
        }
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let wall = started.elapsed().as_secs_f64();
    let begun = begun.expect("the recording began");
    assert!(status.success());
    let (reference, all) = digests(&python_read(&full, true));

    let mut seed: u64 = 0x5eed_0017;
    let mut judged = 0;
    for attempt in 0..10 {
        seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
        let at = Duration::from_secs_f64(begun + 0.2 + u * (wall - begun - 0.2).max(0.1));
        let file = dir().join(format!("killed-{attempt}.mcap"));
        let _ = std::fs::remove_file(&file);
        let mut args = base.to_vec();
        args.extend(sim);
        args.extend(["--record", s(&file)]);
        let mut child = Command::new(harvester_binary())
            .args(&args)
            .current_dir(repo())
            .env("HARVESTER_LOG", "warn,control::recording=trace")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let seen = handed_over(child.stderr.take().unwrap());
        std::thread::sleep(at);
        let killed = Instant::now();
        let finished = child.try_wait().unwrap().is_some();
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let seen = seen.join().unwrap();
        if !file.exists() {
            // Killed before the recording began: nothing was handed over.
            assert!(seen.is_empty(), "try {attempt}: messages but no file");
            eprintln!("try {attempt}: killed at {at:?}, before the recording started");
            continue;
        }
        let fixed = dir().join(format!("repaired-{attempt}.mcap"));
        if attempt == 0 && !finished {
            // Cut short: `check` says so in one line and exits 1 without --repair.
            let out = harvester(&["recording", "check", s(&file)]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{err}");
            assert_eq!(err.trim_end().lines().count(), 1, "{err}");
            assert!(err.contains("--repair"), "{err}");
        }
        let out = harvester(&["recording", "check", s(&file), "--repair", s(&fixed)]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let py = python_read(&fixed, true);
        assert_decodes(&py);
        let (got, present) = digests(&py);
        for (topic, msgs) in &got {
            let all = &reference[topic];
            assert!(
                msgs.len() <= all.len() && msgs[..] == all[..msgs.len()],
                "try {attempt}: {topic} is not a prefix of the complete run's"
            );
        }
        let old: Vec<&HandedOver> = seen
            .iter()
            .filter(|m| killed.duration_since(m.at) > Duration::from_secs(1))
            .collect();
        let lost: Vec<String> = old
            .iter()
            .filter(|m| !present.contains(&(m.topic.clone(), m.sequence)))
            .map(|m| {
                let age = killed.duration_since(m.at).as_secs_f64();
                format!("{} #{} ({age:.2} s old)", m.topic, m.sequence)
            })
            .collect();
        eprintln!(
            "try {attempt}: killed at {:.2} s, {} of {} messages kept; {} handed over, {} of them \
             more than 1 s before the kill, {} of those lost",
            at.as_secs_f64(),
            present.len(),
            all.len(),
            seen.len(),
            old.len(),
            lost.len()
        );
        assert!(lost.is_empty(), "try {attempt}: lost {lost:?}");
        if finished {
            assert_eq!(present, all, "a run that ended keeps everything");
        }
        judged += usize::from(!old.is_empty());
    }
    assert!(
        judged >= 5,
        "only {judged} tries had messages older than 1 s"
    );
}

fn one_line_exit_1(args: &[&str], needle: &str) {
    let out = harvester(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
}

#[test]
fn bad_recordings_and_unwritable_destinations_are_one_line_and_exit_1() {
    let not = dir().join("not.mcap");
    std::fs::write(&not, "this is not a recording\n").unwrap();
    for cmd in [
        vec!["recording", "check", s(&not)],
        vec!["recording", "summary", s(&not)],
        vec!["replay", s(&not)],
    ] {
        one_line_exit_1(&cmd, "not an MCAP file");
    }

    // A complete recording cut in half.
    let whole = dir().join("whole.mcap");
    let out = harvester(&[
        "sim",
        "--crop",
        "goji",
        "--targets",
        "1",
        "--seed",
        "2",
        "--no-detector",
        "--record",
        s(&whole),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&whole).unwrap();
    let half = dir().join("half.mcap");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
    one_line_exit_1(&["recording", "check", s(&half)], "--repair OUT");
    one_line_exit_1(&["replay", s(&half)], "--repair OUT");

    // A recording with no camera topic, written by the Python MCAP writer.
    let logs = dir().join("logs.mcap");
    let script = "import sys, json\n\
                  from mcap.writer import Writer\n\
                  w = Writer(open(sys.argv[1], 'wb'))\n\
                  w.start()\n\
                  s = w.register_schema(name='x', encoding='jsonschema', data=b'{}')\n\
                  c = w.register_channel(topic='/log', message_encoding='json', schema_id=s)\n\
                  w.add_message(channel_id=c, log_time=1, publish_time=1, data=json.dumps({}).encode())\n\
                  w.finish()\n";
    let out = Command::new("python3")
        .args(["-c", script, s(&logs)])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    one_line_exit_1(&["replay", s(&logs)], "no camera topic");

    // A full disk, a folder that cannot be: the run does not start unrecorded.
    let quick = ["sim", "--targets", "1", "--no-detector", "--record"];
    let mut args = quick.to_vec();
    args.push("/dev/full");
    one_line_exit_1(&args, "No space left on device");
    let mut args = quick.to_vec();
    args.push("/dev/null/run.mcap");
    one_line_exit_1(&args, "/dev/null/run.mcap");
}
