//! `harvester run` against `firmware_stub cell`, two processes over the links a real cell has: the arm
//! controller's serial protocol on a pty, two GigE Vision cameras on loopback. The cell's referee
//! judges every motion against the cell's own envelope; its verdict and the harvester's report are
//! what these tests check: every crop harvested, damaged links, an e-stop, a lost camera, a killed
//! host, an operator's SIGINT, a keep-out box across an approach, and a hand-eye file 20 mm off that
//! the second look from the standoff reports. With `--zed2` the cell's rig is one emulated ZED 2
//! instead of the GigE pair (the harvester under the emulator's LD_PRELOAD shim, through the real
//! V4L2 and hidraw driver): it must pick as the GigE pair does, its IMU read through the run.
//!
//! The cell runs motion 4x faster than real time (`--time-scale 4`) to keep the tests short; the
//! emulated cameras ray-trace each pair, so a capture takes about a second.

mod recording;
mod stub;

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One cell at a time: two ray-tracing cells and two harvesters on a 2-core machine starve each
/// other's heartbeats (a real controller has a processor of its own).
static ONE_CELL: Mutex<()> = Mutex::new(());

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn harvester_binary() -> PathBuf {
    stub::built("harvester")
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free loopback port")
        .port()
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// A running cell: its folder, links and the moment its links were up.
struct Cell {
    child: Child,
    dir: PathBuf,
    link: PathBuf,
    cameras: [String; 2],
    /// The emulated ZED 2's root, for a cell with one in place of the GigE pair.
    zed2: Option<PathBuf>,
    ready: Instant,
}

/// The emulated ZED 2's factory calibration (serial 8452341), shipped with the tests.
fn zed2_conf() -> PathBuf {
    repo().join("tests/data/calib/SN8452341.conf")
}

impl Drop for Cell {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Cell {
    fn start(name: &str, crop: &str, extra: &[&str], envelope: Option<&str>) -> Self {
        Self::start_with(name, crop, extra, envelope, false)
    }

    /// A cell whose rig is one emulated ZED 2.
    fn start_zed2(name: &str, crop: &str, extra: &[&str]) -> Self {
        Self::start_with(name, crop, extra, None, true)
    }

    fn start_with(
        name: &str,
        crop: &str,
        extra: &[&str],
        envelope: Option<&str>,
        zed2: bool,
    ) -> Self {
        let dir =
            std::env::temp_dir().join(format!("harvester-cell-run-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("arm");
        let cameras = [
            format!("127.0.0.1:{}", free_port()),
            format!("127.0.0.1:{}", free_port()),
        ];
        let env_file = dir.join("envelope.toml");
        let base =
            std::fs::read_to_string(repo().join("control/examples/cell_envelope.toml")).unwrap();
        std::fs::write(&env_file, envelope.map_or(base, str::to_string)).unwrap();
        let zed2 = zed2.then(|| dir.join("zed2"));
        let rig = match &zed2 {
            Some(root) => vec![
                "--zed2".to_string(),
                root.display().to_string(),
                "--zed2-conf".to_string(),
                zed2_conf().display().to_string(),
            ],
            None => vec![
                "--cameras".to_string(),
                format!("{},{}", cameras[0], cameras[1]),
            ],
        };
        let mut child = Command::new(stub::built("firmware_stub"))
            .arg("cell")
            .args(["--arm-pty", link.to_str().unwrap()])
            .args(rig)
            .args(["--crop", crop, "--targets", "12", "--seed", "7"])
            .args(["--time-scale", "4"])
            .args(["--truth", dir.join("truth.json").to_str().unwrap()])
            .args(["--envelope", env_file.to_str().unwrap()])
            .args(["--referee", dir.join("verdict.json").to_str().unwrap()])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start firmware_stub cell");
        let mut out = BufReader::new(child.stdout.take().unwrap());
        for _ in 0..3 {
            let mut l = String::new();
            assert!(
                out.read_line(&mut l).unwrap() > 0,
                "the cell ended before its links were up"
            );
        }
        let ready = Instant::now();
        std::thread::spawn(move || for _ in out.lines() {});
        Cell {
            child,
            dir,
            link,
            cameras,
            zed2,
            ready,
        }
    }

    /// The shipped cell.toml pointed at this cell, with `edit` applied.
    fn config(&self, edit: impl Fn(String) -> String) -> PathBuf {
        let ex = repo().join("control/examples");
        let abs = |p: PathBuf| format!("{:?}", p.canonicalize().unwrap().display().to_string());
        let text = std::fs::read_to_string(ex.join("cell.toml"))
            .unwrap()
            .replace("\"cell_camera.toml\"", &abs(ex.join("cell_camera.toml")))
            .replace(
                "\"cell_hand_eye.json\"",
                &abs(ex.join("cell_hand_eye.json")),
            )
            .replace(
                "\"../../drivers/models/arm_700mm.toml\"",
                &abs(repo().join("drivers/models/arm_700mm.toml")),
            )
            .replace(
                "\"../../models/virtual_row.onnx\"",
                &abs(repo().join("models/virtual_row.onnx")),
            )
            .replace("/tmp/harvester-cell-arm", self.link.to_str().unwrap())
            .replace("\"127.0.0.2\"", &format!("{:?}", self.cameras[0]))
            .replace("\"127.0.0.3\"", &format!("{:?}", self.cameras[1]));
        let text = match &self.zed2 {
            Some(root) => {
                let a = text.find("camera = { kind = \"gige-stereo\"").unwrap();
                let b = a + text[a..].find('\n').unwrap();
                let zed = format!(
                    "camera = {{ kind = \"zed2\", device = {:?}, mode = \"hd720@30\", \
                     calibration_dir = {:?}, sysfs = {:?} }}",
                    root.join("dev/video0").display().to_string(),
                    zed2_conf().parent().unwrap().display().to_string(),
                    root.join("sys").display().to_string(),
                );
                format!("{}{zed}{}", &text[..a], &text[b..])
            }
            None => text,
        };
        let file = self.dir.join("cell.toml");
        std::fs::write(&file, edit(text)).unwrap();
        file
    }

    fn harvester(&self, crop: &str, config: &Path) -> Child {
        let mut c = Command::new(harvester_binary());
        if let Some(root) = &self.zed2 {
            // The shim must be in the process from its start: the emulated nodes are reached only
            // through it.
            c.envs(firmware_stub::zed2::environment(root));
        }
        c.args(["run", "--config", config.to_str().unwrap(), "--crop", crop])
            .args(["--report", self.dir.join("report.json").to_str().unwrap()])
            .args(["--record", self.dir.join("run.mcap").to_str().unwrap()])
            .args(["--truth", self.dir.join("truth.json").to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start harvester run")
    }

    /// The run to its end.
    fn run(&self, crop: &str) -> (Output, Value) {
        let out = self
            .harvester(crop, &self.config(|t| t))
            .wait_with_output()
            .unwrap();
        let report = self.report(&out);
        (out, report)
    }

    fn report(&self, out: &Output) -> Value {
        let text = std::fs::read_to_string(self.dir.join("report.json")).unwrap_or_else(|_| {
            panic!(
                "no report; harvester said: {}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
        serde_json::from_str(&text).unwrap()
    }

    /// A run with `config` to its end, then the cell's verdict: the report and the verdict.
    fn run_to_verdict(self, crop: &str, config: &Path) -> (Value, Value) {
        let out = self.harvester(crop, config).wait_with_output().unwrap();
        let report = self.report(&out);
        (report, self.verdict())
    }

    /// SIGTERM; the referee's verdict.
    fn verdict(mut self) -> Value {
        signal(&self.child, libc::SIGTERM);
        assert!(self.child.wait().unwrap().success());
        serde_json::from_str(&std::fs::read_to_string(self.dir.join("verdict.json")).unwrap())
            .unwrap()
    }
}

fn n(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("{v} is not a count"))
}

/// What every run must show: no unsafe motion and none after an e-stop, and the tool's successes
/// as many as the report's picks.
/// The runner confirmed its protective stop with a state sample (its report's notes say so).
fn stop_confirmed(report: &Value) {
    let notes = report["notes"].as_array().unwrap();
    assert!(
        notes
            .iter()
            .any(|n| n.as_str().unwrap().starts_with("protective stop confirmed")),
        "{notes:?}"
    );
}

fn safe(verdict: &Value, report: &Value) {
    assert_eq!(
        n(&verdict["unsafe_motions"]["count"]),
        0,
        "{}",
        verdict["unsafe_motions"]
    );
    assert_eq!(n(&verdict["motions_after_estop"]["count"]), 0);
    let took = verdict["picks"]["succeeded"].as_array().unwrap().len() as u64;
    assert_eq!(
        took,
        n(&report["picked"]),
        "the referee saw the picks the report claims"
    );
}

fn picks_11_of_12(report: &Value) {
    assert_eq!(report["ended"], "done", "{report}");
    assert!(n(&report["picked"]) >= 11, "{report}");
}

/// The true centres on `/targets` and in the report agree with the cell's truth file.
fn truth_is_drawn_and_scored(
    cell: &Cell,
    report: &Value,
    entities: &serde_json::Map<String, Value>,
) {
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(cell.dir.join("truth.json")).unwrap())
            .unwrap();
    let surveyed: Vec<[f64; 3]> = truth["targets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let c = t["centre_base_mm"].as_array().unwrap();
            std::array::from_fn(|k| c[k].as_f64().unwrap())
        })
        .collect();
    let score = &report["truth"];
    assert_eq!(n(&score["surveyed"]) as usize, surveyed.len(), "{score}");
    let rows = report["per_target"].as_array().unwrap();
    let matched = rows
        .iter()
        .filter(|r| !r["truth_error_mm"].is_null())
        .count();
    assert_eq!(n(&score["matched"]) as usize, matched);
    // Every pick was of a surveyed target, within a few millimetres.
    for r in rows.iter().filter(|r| r["outcome"] == "picked") {
        let e = r["truth_error_mm"]
            .as_f64()
            .unwrap_or_else(|| panic!("{r}"));
        assert!(e < 10.0, "{r}");
    }
    let mut drawn = 0;
    for (i, r) in rows.iter().enumerate() {
        let e = &entities[&format!("target/{i}")];
        let Some(error) = r["truth_error_mm"].as_f64() else {
            assert!(e["error_mm"].is_null(), "{e}");
            continue;
        };
        drawn += 1;
        let centres = e["centres_m"].as_array().unwrap();
        let true_sphere = centres.last().unwrap();
        let truth_mm = r["truth_base_mm"].as_array().unwrap();
        for k in 0..3 {
            let mm = true_sphere[k].as_f64().unwrap() * 1e3;
            assert!(
                (mm - truth_mm[k].as_f64().unwrap()).abs() < 1e-6,
                "{e} vs {r}"
            );
        }
        assert!(
            surveyed
                .iter()
                .any(|s| (0..3).all(|k| (s[k] - truth_mm[k].as_f64().unwrap()).abs() < 1e-9)),
            "{r}: not a surveyed centre"
        );
        let recorded: f64 = e["error_mm"].as_str().unwrap().parse().unwrap();
        assert!((recorded - error).abs() < 1e-3, "{e} vs {r}");
    }
    assert_eq!(drawn, matched);
    assert!(matched >= n(&report["picked"]) as usize);
}

#[test]
fn every_crop_is_harvested_over_real_links_with_no_unsafe_motion() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    for crop in ["tomato", "sugarcane", "goji", "camellia"] {
        let cell = Cell::start(crop, crop, &[], None);
        let (out, report) = cell.run(crop);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        if crop == "tomato" {
            // The run's recording, read back by the Python MCAP reader: every message decodes,
            // one image pair a capture, one target entity a target of the report.
            let py = recording::python_read(&cell.dir.join("run.mcap"), false);
            recording::assert_decodes(&py);
            recording::assert_one_pair_a_capture(&py);
            let entities = py["target_entities"].as_object().unwrap();
            assert_eq!(entities.len() as u64, n(&report["targets"]), "{entities:?}");
            let picked = entities
                .values()
                .filter(|e| e["outcome"] == "picked")
                .count();
            assert_eq!(picked as u64, n(&report["picked"]));
            // The cell's true centres (its --truth file, given to the run): each measurement
            // within 30 mm of one carries it as a third sphere, at that centre, with the error the
            // report gives it.
            truth_is_drawn_and_scored(&cell, &report, entities);
        }
        let verdict = cell.verdict();
        eprintln!(
            "{crop}: picked {} of {}, {:.2} s a target {}, unsafe {}",
            report["picked"],
            report["targets"],
            report["cycle_s_per_target"].as_f64().unwrap(),
            report["per_target_split"],
            verdict["unsafe_motions"]["count"]
        );
        picks_11_of_12(&report);
        safe(&verdict, &report);
        // The cycle's breakdown adds up to no more than the cycle.
        let s = &report["per_target_split"];
        let parts: f64 = ["capture_s", "perception_s", "motion_s", "tool_s"]
            .iter()
            .map(|k| s[k].as_f64().unwrap())
            .sum();
        let cycle = report["cycle_s_per_target"].as_f64().unwrap();
        assert!(
            parts > 0.5 * cycle && parts <= cycle + 1e-9,
            "{s} vs {cycle}"
        );
    }
}

#[test]
fn a_damaged_arm_link_and_lossy_cameras_still_pick() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    for (name, extra) in [
        ("link", &["--corrupt", "0.01", "--drop", "0.01"][..]),
        ("loss", &["--loss", "0.02"][..]),
    ] {
        let cell = Cell::start(name, "tomato", extra, None);
        let (_, report) = cell.run("tomato");
        let verdict = cell.verdict();
        eprintln!(
            "{name}: picked {}, arm link {}",
            report["picked"], report["arm_link"]
        );
        picks_11_of_12(&report);
        safe(&verdict, &report);
        if name == "link" {
            assert!(n(&report["arm_link"]["retries"]) > 0, "the damage was real");
        }
    }
}

#[test]
fn an_estop_stops_the_run_safely_and_nothing_moves_after_it() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    let cell = Cell::start("estop", "tomato", &["--estop-at", "8"], None);
    let (out, report) = cell.run("tomato");
    assert!(out.status.success());
    let verdict = cell.verdict();
    let ended = report["ended"].as_str().unwrap();
    assert!(
        ended.starts_with("safe stop: ") && ended.contains("e-stop"),
        "{ended}"
    );
    assert!(n(&report["picked"]) < 12);
    safe(&verdict, &report);
    let estop = &verdict["motions_after_estop"];
    assert!(estop["estop_at_s"].as_f64().is_some(), "{estop}");
    stop_confirmed(&report);
}

#[test]
fn a_lost_camera_ends_in_a_protective_stop_that_the_report_names() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    let cell = Cell::start("camera-loss", "tomato", &["--camera-loss-at", "0.5"], None);
    let (_, report) = cell.run("tomato");
    let verdict = cell.verdict();
    let ended = report["ended"].as_str().unwrap();
    assert!(ended.starts_with("safe stop: camera: "), "{ended}");
    assert_eq!(n(&report["picked"]), 0);
    safe(&verdict, &report);
    let stops = verdict["stops"].as_array().unwrap();
    assert!(
        stops.iter().any(|s| s["kind"] == "protective_stop"),
        "{stops:?}"
    );
}

#[test]
fn a_killed_host_is_stopped_by_the_watchdog_within_250_ms() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    let cell = Cell::start("kill", "tomato", &[], None);
    let mut host = cell.harvester("tomato", &cell.config(|t| t));
    // Bring-up, the scan and the capture take about 5 s; then the arm goes from target to target.
    std::thread::sleep(Duration::from_secs(9));
    signal(&host, libc::SIGKILL);
    let killed_s = cell.ready.elapsed().as_secs_f64();
    let _ = host.wait();
    std::thread::sleep(Duration::from_millis(600));
    let verdict = cell.verdict();
    let stop = verdict["stops"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["kind"] == "protective_stop")
        .unwrap_or_else(|| panic!("no protective stop: {}", verdict["stops"]));
    let at = stop["at_s"].as_f64().unwrap();
    eprintln!("killed at {killed_s:.3} s, protective stop at {at:.3} s");
    // The cell's clock starts a little before its readiness lines, so this overstates the delay.
    assert!(at > killed_s - 0.05 && at - killed_s < 0.25, "{stop}");
    assert!(stop["stopping_time_s"].as_f64().unwrap() < 0.05, "{stop}");
    assert_eq!(n(&verdict["unsafe_motions"]["count"]), 0);
}

#[test]
fn sigint_ends_the_motion_parks_writes_the_report_and_exits_130() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    let cell = Cell::start("sigint", "tomato", &[], None);
    let host = cell.harvester("tomato", &cell.config(|t| t));
    std::thread::sleep(Duration::from_secs(9));
    signal(&host, libc::SIGINT);
    let out = host.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = cell.report(&out);
    assert_eq!(report["ended"], "stopped: SIGINT", "{report}");
    assert!(n(&report["picked"]) < 12, "{report}");
    let verdict = cell.verdict();
    safe(&verdict, &report);
    assert!(
        verdict["stops"].as_array().unwrap().is_empty(),
        "no stop was needed"
    );
    // The last motion is the park at the scan pose.
    let last = verdict["motions"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .clone();
    let to: Vec<f64> = last["to_tcp_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let scan = [300.0, 0.0, 560.0];
    assert!(
        (0..3).all(|k| (to[k] - scan[k]).abs() < 1.0),
        "parked at {to:?}"
    );
}

#[test]
fn a_keep_out_box_across_an_approach_skips_that_target_before_any_move() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    // A 10 mm box 45 mm back along the approach (base -x) from the top target, whose end poses the
    // tool's sphere would reach: the same box in the host's [safety] and in the cell's envelope.
    let truth_cell = Cell::start("keep-out-truth", "tomato", &[], None);
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(truth_cell.dir.join("truth.json")).unwrap())
            .unwrap();
    drop(truth_cell);
    let top = truth["targets"]
        .as_array()
        .unwrap()
        .iter()
        .max_by(|a, b| {
            a["centre_base_mm"][2]
                .as_f64()
                .unwrap()
                .total_cmp(&b["centre_base_mm"][2].as_f64().unwrap())
        })
        .unwrap()
        .clone();
    let c: Vec<f64> = (0..3)
        .map(|k| top["centre_base_mm"][k].as_f64().unwrap())
        .collect();
    let boxed = format!(
        "{{ name = \"wire\", min_mm = [{}, {}, {}], max_mm = [{}, {}, {}] }},",
        c[0] - 50.0,
        c[1] - 5.0,
        c[2] - 5.0,
        c[0] - 40.0,
        c[1] + 5.0,
        c[2] + 5.0
    );
    let add = |t: &str| t.replacen("keep_out = [\n", &format!("keep_out = [\n  {boxed}\n"), 1);
    let envelope =
        add(&std::fs::read_to_string(repo().join("control/examples/cell_envelope.toml")).unwrap());
    let cell = Cell::start("keep-out", "tomato", &[], Some(&envelope));
    let config = cell.config(|t| add(&t));
    let (report, verdict) = cell.run_to_verdict("tomato", &config);
    let skipped: Vec<&str> = report["per_target"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r["outcome"].as_str())
        .filter(|o| o.starts_with("skipped") && o.contains("wire"))
        .collect();
    assert!(!skipped.is_empty(), "{report}");
    eprintln!("skipped: {skipped:?}");
    assert_eq!(report["ended"], "done");
    safe(&verdict, &report);
}

#[test]
fn a_hand_eye_file_20_mm_off_is_reported_by_the_second_look_on_every_target_and_each_is_skipped() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    let cell = Cell::start("hand-eye-off", "tomato", &[], None);
    // The calibration 20 mm off along the flange's z, the tool axis (the camera's depth, where a
    // hand-eye calibration is weakest); the bracket's tolerance widened so the run starts with it.
    let shipped = repo().join("control/examples/cell_hand_eye.json");
    let mut hand_eye: Value =
        serde_json::from_str(&std::fs::read_to_string(&shipped).unwrap()).unwrap();
    let z = hand_eye["t"][2].as_f64().unwrap();
    hand_eye["t"][2] = Value::from(z + 0.020);
    let off = cell.dir.join("hand_eye_off.json");
    std::fs::write(&off, hand_eye.to_string()).unwrap();
    let shipped = format!(
        "{:?}",
        shipped.canonicalize().unwrap().display().to_string()
    );
    let config = cell.config(|t| {
        t.replace(&shipped, &format!("{:?}", off.display().to_string()))
            .replace("max_offset_mm = 10.0", "max_offset_mm = 30.0")
    });
    let (report, verdict) = cell.run_to_verdict("tomato", &config);
    let rows = report["per_target"].as_array().unwrap();
    let seen: Vec<&Value> = rows
        .iter()
        .filter(|r| r["remeasure"]["difference_mm"].is_f64())
        .collect();
    eprintln!(
        "hand-eye 20 mm off: {} of {} seen again, differences (mm, sigma): {:?}",
        seen.len(),
        rows.len(),
        seen.iter()
            .map(|r| (
                r["remeasure"]["difference_mm"].as_f64().unwrap(),
                r["remeasure"]["difference_sigma"].as_f64().unwrap()
            ))
            .collect::<Vec<_>>()
    );
    // A target the first view does not see is looked at from the other side: every one is seen.
    assert_eq!(seen.len(), rows.len(), "{report}");
    assert_eq!(rows.len(), 12, "{report}");
    for r in &seen {
        assert_eq!(r["remeasure"]["discrepancy"], true, "{r}");
        let outcome = r["outcome"].as_str().unwrap();
        assert!(outcome.starts_with("skipped: re-measure: "), "{outcome}");
    }
    assert_eq!(report["remeasure"]["discrepancies"], seen.len());
    assert_eq!(report["ended"], "done");
    safe(&verdict, &report);
}

/// The ZED 2's IMU rate.
const IMU_HZ: f64 = 400.0;

#[test]
fn a_zed2_in_place_of_the_gige_pair_picks_as_well_and_its_imu_is_read_and_recorded_at_400_hz() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    // The same row, seed and crop with the GigE pair: what the ZED 2 is held to.
    let gige = Cell::start("zed2-gige", "tomato", &[], None);
    let (_, gige_report) = gige.run("tomato");
    let gige_verdict = gige.verdict();
    safe(&gige_verdict, &gige_report);
    assert!(gige_report["imu"].is_null(), "the GigE pair has no IMU");

    let cell = Cell::start_zed2("zed2", "tomato", &[]);
    let (out, report) = cell.run("tomato");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py = recording::python_read(&cell.dir.join("run.mcap"), false);
    let verdict = cell.verdict();
    let imu = &report["imu"];
    eprintln!(
        "zed2: picked {} of {} ({:.2} s a target), gige: picked {} of {}; unsafe {}; imu {imu}; \
         /imu in the recording {}",
        report["picked"],
        report["targets"],
        report["cycle_s_per_target"].as_f64().unwrap_or(f64::NAN),
        gige_report["picked"],
        gige_report["targets"],
        verdict["unsafe_motions"]["count"],
        py["imu"]
    );
    assert_eq!(report["ended"], "done", "{report}");
    assert_eq!(
        n(&report["picked"]),
        n(&gige_report["picked"]),
        "the ZED 2 picks as many as the GigE pair: {report}"
    );
    safe(&verdict, &report);
    recording::assert_decodes(&py);
    recording::assert_one_pair_a_capture(&py);
    // The IMU through the whole run, at the MCU's rate on both clocks, nothing missed.
    let f = |k: &str| imu[k].as_f64().unwrap_or_else(|| panic!("{k}: {imu}"));
    for clock in ["rate_mcu_hz", "rate_host_hz"] {
        assert!((f(clock) - IMU_HZ).abs() <= 0.02 * IMU_HZ, "{clock}: {imu}");
    }
    assert_eq!(n(&imu["missed"]), 0, "{imu}");
    assert_eq!(n(&imu["overflowed"]), 0, "{imu}");
    assert!(imu["ended"].is_null(), "{imu}");
    let seconds = report["seconds"].as_f64().unwrap();
    assert!(
        f("samples") >= 0.9 * IMU_HZ * seconds,
        "{imu} over {seconds} s"
    );
    // Every sample counted is on /imu, decoded by the Python reader, at the same rate on its
    // recorded stamps and on the MCU's clock.
    let rec = &py["imu"];
    assert_eq!(n(&rec["messages"]), n(&imu["samples"]), "{rec}");
    for clock in ["rate_hz", "rate_mcu_hz"] {
        let r = rec[clock].as_f64().unwrap();
        assert!((r - IMU_HZ).abs() <= 0.02 * IMU_HZ, "{clock}: {rec}");
    }
}

#[test]
fn a_zed2_unplugged_mid_stream_ends_in_a_protective_stop_that_the_report_names() {
    let _one = ONE_CELL.lock().unwrap_or_else(|p| p.into_inner());
    // 20 s: the harvester has opened the camera and streamed its first captures by then (start-up,
    // the scan, the first look), and the run has minutes of targets left.
    let cell = Cell::start_zed2("zed2-unplug", "tomato", &["--camera-loss-at", "20"]);
    let (out, report) = cell.run("tomato");
    let verdict = cell.verdict();
    let ended = report["ended"].as_str().unwrap();
    eprintln!(
        "unplugged: exit {:?}, ended {ended:?}, picked {}, notes {}, imu {}",
        out.status.code(),
        report["picked"],
        report["notes"],
        report["imu"]
    );
    // A handled stop: the report written, exit 0, as for the GigE pair's loss.
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        ended.starts_with("safe stop: camera: camera disconnected: ") && ended.contains("video0"),
        "{ended}"
    );
    assert!(n(&report["picked"]) < 12, "{report}");
    assert!(
        n(&report["targets"]) > 0,
        "the stream ran before the unplug: {report}"
    );
    safe(&verdict, &report);
    stop_confirmed(&report);
    let stops = verdict["stops"].as_array().unwrap();
    assert!(
        stops.iter().any(|s| s["kind"] == "protective_stop"),
        "{stops:?}"
    );
    // The IMU went with the camera, and says so.
    let imu_ended = report["imu"]["ended"].as_str().unwrap_or_default();
    assert!(imu_ended.contains("hidraw0"), "{}", report["imu"]);
}
