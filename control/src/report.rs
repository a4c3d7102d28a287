//! The harvest report: one row a true target, scored against the simulator's ground truth.

use crate::remeasure::Remeasured;
use serde::Serialize;
use std::fmt::Write;
use std::path::Path;

/// Writes `report` as pretty JSON to `path` atomically: to a temporary file beside it, then
/// renamed over it, so a reader (or a run killed while writing) never sees half a report.
pub fn write_atomic<R: Serialize>(path: &Path, report: &R) -> Result<(), String> {
    let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
    let name = path
        .file_name()
        .map_or_else(|| "report".into(), |n| n.to_string_lossy().into_owned());
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let fail = |e: std::io::Error| format!("{}: cannot write report: {e}", path.display());
    std::fs::write(&tmp, format!("{text}\n")).map_err(fail)?;
    std::fs::rename(&tmp, path).map_err(fail)
}

/// A measurement within this of a true centre is that target's (the simulator's scoring radius:
/// about a fruit's radius, so that a neighbour is never taken for it).
pub const TRUTH_MATCH_RADIUS_M: f64 = 0.03;

/// The true centre nearest `at` within [`TRUTH_MATCH_RADIUS_M`], base frame, metres.
pub fn nearest_truth(truth: &[[f64; 3]], at: [f64; 3]) -> Option<[f64; 3]> {
    let at = nalgebra::Vector3::from(at);
    truth
        .iter()
        .map(|t| (t, (nalgebra::Vector3::from(*t) - at).norm()))
        .filter(|(_, d)| *d < TRUTH_MATCH_RADIUS_M)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(t, _)| *t)
}

/// A target's second look from the standoff ([`crate::remeasure`]), millimetres.
#[derive(Clone, Debug, Serialize)]
pub struct RemeasureRow {
    /// The scan's estimate, base frame; the estimate the arm went for is the row's measurement.
    pub scan_base_mm: Option<[f64; 3]>,
    /// The fused estimate less the scan's.
    pub correction_mm: Option<[f64; 3]>,
    /// The distance between the scan's and the standoff's estimates, and the same in sigma.
    pub difference_mm: Option<f64>,
    pub difference_sigma: Option<f64>,
    /// The two looks disagree beyond 3 sigma.
    pub discrepancy: bool,
    /// Why the target was not looked at again, or not seen again.
    pub unavailable: Option<String>,
}

impl From<&Remeasured> for RemeasureRow {
    fn from(r: &Remeasured) -> Self {
        let discrepancy = r.is_discrepant();
        match r {
            Remeasured::Fused {
                scan,
                correction,
                difference,
                sigma,
            } => Self {
                scan_base_mm: Some((scan.coords() * 1e3).into()),
                correction_mm: Some((correction * 1e3).into()),
                difference_mm: Some(difference * 1e3),
                difference_sigma: Some(*sigma),
                discrepancy,
                unavailable: None,
            },
            Remeasured::Unavailable(why) => Self {
                scan_base_mm: None,
                correction_mm: None,
                difference_mm: None,
                difference_sigma: None,
                discrepancy,
                unavailable: Some(why.clone()),
            },
        }
    }
}

/// Of a run's second looks: how many fused, and how many of those disagreed beyond 3 sigma.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct RemeasureSummary {
    pub fused: usize,
    pub discrepancies: usize,
    pub unavailable: usize,
}

impl RemeasureSummary {
    pub fn of<'a>(rows: impl IntoIterator<Item = &'a RemeasureRow>) -> Self {
        let mut s = Self::default();
        for r in rows {
            match r.unavailable {
                Some(_) => s.unavailable += 1,
                None => s.fused += 1,
            }
            s.discrepancies += usize::from(r.discrepancy);
        }
        s
    }
}

/// The table's cell for a second look: the difference in mm, `!` beyond 3 sigma.
fn remeasure_cell(r: &Option<RemeasureRow>) -> String {
    match r {
        Some(RemeasureRow {
            difference_mm: Some(d),
            discrepancy,
            ..
        }) => format!("{d:.2}{}", if *discrepancy { "!" } else { "" }),
        Some(_) => "none".to_string(),
        None => "-".to_string(),
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TargetRow {
    pub id: usize,
    pub truth_base_mm: [f64; 3],
    /// The measurement the arm acted on (or the one it skipped), base frame.
    pub measured_base_mm: Option<[f64; 3]>,
    pub error_mm: Option<f64>,
    /// `picked`, `missed`, `not found`, or `skipped: <reason>`.
    pub outcome: String,
    pub cycle_s: Option<f64>,
    pub truth_radius_mm: f64,
    pub measured_radius_mm: Option<f64>,
    /// The second look, where the run re-measures; with the scan's own error against the truth.
    pub remeasure: Option<RemeasureRow>,
    pub scan_error_mm: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub crop: String,
    pub seed: u64,
    pub targets: usize,
    pub attempted: usize,
    pub picked: usize,
    pub found: usize,
    /// Measurements that matched no true target.
    pub false_detections: usize,
    pub mean_error_mm: Option<f64>,
    pub max_error_mm: Option<f64>,
    pub sim_seconds: f64,
    pub sim_seconds_per_target: f64,
    pub wall_seconds: f64,
    pub localizer: String,
    pub mount: String,
    pub light: String,
    /// How the run ended: `done` or `safe stop: <reason>`.
    pub ended: String,
    pub arm_link: ArmLinkReport,
    /// With `--arm can`: how each emulated drive ended (the emulator's ground truth).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub can_drives: Option<Vec<CanDriveRow>>,
    pub remeasure: RemeasureSummary,
    pub per_target: Vec<TargetRow>,
}

/// One emulated CAN drive at the end of a simulated run.
#[derive(Clone, Debug, Serialize)]
pub struct CanDriveRow {
    pub node: u8,
    /// Its CiA 402 state, as `Debug` names it (`SwitchOnDisabled`, `OperationEnabled`, ...).
    pub state: String,
    /// When it first entered quick stop, simulated seconds (its SYNC-driven time), if it did.
    pub quick_stop_s: Option<f64>,
    /// Its velocity as it entered quick stop, rad/s (non-zero: the stop came mid-move).
    pub quick_stop_velocity_rad_s: Option<f64>,
}

/// What crossed the arm's link (the serial protocol, or the CAN bus) during the run.
#[derive(Clone, Debug, Serialize)]
pub struct ArmLinkReport {
    pub transport: String,
    /// Commands sent, each counted once.
    pub commands: u64,
    /// Retransmissions after a lost or damaged answer (0 on a clean link).
    pub retries: u64,
    pub timeouts: u64,
    /// Received frames dropped for a bad checksum.
    pub crc_rejected: u64,
    /// Why the arm stopped by itself, as it says (an arm of CAN drives: the node and the cause,
    /// `node 3: heartbeat lost`); none where it did not, or where its link does not say.
    pub stop_reason: Option<String>,
}

impl ArmLinkReport {
    /// The link of a report written while the run goes on (after each target): its counts are
    /// read once, at the end.
    pub fn counted_at_the_end() -> Self {
        Self {
            transport: "counted at the end".to_string(),
            commands: 0,
            retries: 0,
            timeouts: 0,
            crc_rejected: 0,
            stop_reason: None,
        }
    }
}

fn mm3(v: &Option<[f64; 3]>) -> String {
    match v {
        Some([x, y, z]) => format!("{x:7.1} {y:7.1} {z:7.1}"),
        None => format!("{:>23}", "-"),
    }
}

impl Report {
    /// The table printed after a run.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>3}  {:>23}  {:>23}  {:>8}  {:>7}  {:>7}  outcome",
            "id", "truth base XYZ (mm)", "measured base XYZ (mm)", "err (mm)", "re-meas", "cycle s"
        );
        for r in &self.per_target {
            let err = r.error_mm.map_or("-".to_string(), |e| format!("{e:.2}"));
            let cyc = r.cycle_s.map_or("-".to_string(), |c| format!("{c:.2}"));
            let _ = writeln!(
                s,
                "{:>3}  {}  {}  {:>8}  {:>7}  {:>7}  {}",
                r.id,
                mm3(&Some(r.truth_base_mm)),
                mm3(&r.measured_base_mm),
                err,
                remeasure_cell(&r.remeasure),
                cyc,
                r.outcome
            );
        }
        let f = |v: Option<f64>| v.map_or("-".to_string(), |e| format!("{e:.2}"));
        let _ = writeln!(
            s,
            "{}: {} targets, {} found, {} attempted, {} picked; error mean {} mm, max {} mm; \
             {:.2} sim s a target, {:.1} s wall; {} arm commands over the serial link; {}",
            self.crop,
            self.targets,
            self.found,
            self.attempted,
            self.picked,
            f(self.mean_error_mm),
            f(self.max_error_mm),
            self.sim_seconds_per_target,
            self.wall_seconds,
            self.arm_link.commands,
            self.ended
        );
        s
    }
}

/// One target of `harvester run`: what the harvester measured and did (no ground truth in the field).
#[derive(Clone, Debug, Serialize)]
pub struct RunRow {
    /// The measurement the arm acted on (or the one it skipped), base frame.
    pub measured_base_mm: [f64; 3],
    pub measured_radius_mm: Option<f64>,
    /// `picked`, `missed: <reason>` or `skipped: <reason>`.
    pub outcome: String,
    pub cycle_s: Option<f64>,
    /// Of the cycle: the arm's moves and the tool's actions.
    pub motion_s: f64,
    pub tool_s: f64,
    /// The second look, where the run re-measures.
    pub remeasure: Option<RemeasureRow>,
    /// With `--truth`: the surveyed centre this measurement is of (the nearest within
    /// [`TRUTH_MATCH_RADIUS_M`]), and the distance between them.
    pub truth_base_mm: Option<[f64; 3]>,
    pub truth_error_mm: Option<f64>,
}

/// A run measured against surveyed true centres (`harvester run --truth FILE`).
#[derive(Clone, Debug, Serialize)]
pub struct TruthScore {
    pub file: String,
    /// Surveyed targets in the file.
    pub surveyed: usize,
    /// Measurements within [`TRUTH_MATCH_RADIUS_M`] of one of them.
    pub matched: usize,
    pub mean_error_mm: Option<f64>,
    pub max_error_mm: Option<f64>,
}

impl TruthScore {
    pub fn of(file: &str, surveyed: usize, rows: &[RunRow]) -> Self {
        let errors: Vec<f64> = rows.iter().filter_map(|r| r.truth_error_mm).collect();
        Self {
            file: file.to_string(),
            surveyed,
            matched: errors.len(),
            mean_error_mm: (!errors.is_empty())
                .then(|| errors.iter().sum::<f64>() / errors.len() as f64),
            max_error_mm: errors.iter().copied().reduce(f64::max),
        }
    }
}

/// The report of `harvester run`, in the layout of [`Report`] less what needs ground truth.
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub crop: String,
    /// Measurements the run acted on or skipped.
    pub targets: usize,
    pub attempted: usize,
    pub picked: usize,
    pub missed: usize,
    pub skipped: usize,
    /// Wall seconds from the first command after bring-up to the end.
    pub seconds: f64,
    /// The run's time over the targets attempted, and its breakdown the same way.
    pub cycle_s_per_target: Option<f64>,
    pub per_target_split: Option<Breakdown>,
    /// The whole run's time by what it was spent on.
    pub split: Breakdown,
    pub localizer: String,
    pub mount: String,
    /// How the run ended: `done` or `safe stop: <reason>`.
    pub ended: String,
    pub arm_link: ArmLinkReport,
    pub supervisor: SupervisorReport,
    pub remeasure: RemeasureSummary,
    /// Stops and how they were confirmed.
    pub notes: Vec<String>,
    /// Against the surveyed true centres, with `--truth`.
    pub truth: Option<TruthScore>,
    /// The camera's IMU over the run, for a camera that has one (a ZED 2).
    pub imu: Option<ImuReport>,
    pub per_target: Vec<RunRow>,
}

/// What the camera's IMU delivered while the run went on.
#[derive(Clone, Debug, Serialize)]
pub struct ImuReport {
    /// Its node (a ZED 2's sensor MCU: hidraw).
    pub node: String,
    pub samples: u64,
    /// Samples per second on the MCU's clock and on the host's (first to last sample).
    pub rate_mcu_hz: f64,
    pub rate_host_hz: f64,
    /// Samples the MCU's timestamps say were missed, and samples the reader's queue dropped.
    pub missed: u64,
    pub overflowed: u64,
    /// Why the stream ended before the run did, if it did (the camera unplugged).
    pub ended: Option<String>,
}

/// What the safety supervisor did with the moves of a run.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SupervisorReport {
    /// Moves sent on to the arm.
    pub forwarded: u32,
    /// Of those, sent with a lowered speed.
    pub capped: u32,
    /// Moves refused before anything was sent.
    pub refused: u32,
    pub reduced_speed: bool,
}

/// Seconds spent taking pairs, localising, moving and acting.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Breakdown {
    pub capture_s: f64,
    pub perception_s: f64,
    pub motion_s: f64,
    pub tool_s: f64,
}

impl RunReport {
    /// The table printed after a run.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>3}  {:>23}  {:>7}  {:>7}  {:>7}  {:>7}  outcome",
            "#", "measured base XYZ (mm)", "re-meas", "cycle s", "move s", "tool s"
        );
        for (i, r) in self.per_target.iter().enumerate() {
            let cyc = r.cycle_s.map_or("-".to_string(), |c| format!("{c:.2}"));
            let _ = writeln!(
                s,
                "{:>3}  {}  {:>7}  {:>7}  {:>7.2}  {:>7.2}  {}",
                i,
                mm3(&Some(r.measured_base_mm)),
                remeasure_cell(&r.remeasure),
                cyc,
                r.motion_s,
                r.tool_s,
                r.outcome
            );
        }
        let per = match (self.cycle_s_per_target, self.per_target_split) {
            (Some(c), Some(b)) => format!(
                "{c:.2} s a target (capture {:.2}, perception {:.2}, motion {:.2}, tool {:.2})",
                b.capture_s, b.perception_s, b.motion_s, b.tool_s
            ),
            _ => "no target attempted".to_string(),
        };
        let _ = writeln!(
            s,
            "{}: {} targets, {} attempted, {} picked, {} missed, {} skipped; {per}; {:.1} s; \
             {} arm commands, {} retries; {}",
            self.crop,
            self.targets,
            self.attempted,
            self.picked,
            self.missed,
            self.skipped,
            self.seconds,
            self.arm_link.commands,
            self.arm_link.retries,
            self.ended
        );
        if let Some(t) = &self.truth {
            let errors = match (t.mean_error_mm, t.max_error_mm) {
                (Some(mean), Some(max)) => format!("error mean {mean:.2} mm, max {max:.2} mm"),
                _ => "no error".to_string(),
            };
            let _ = writeln!(
                s,
                "against {}: {} of {} measurements within {:.0} mm of the {} surveyed centres; \
                 {errors}",
                t.file,
                t.matched,
                self.targets,
                TRUTH_MATCH_RADIUS_M * 1e3,
                t.surveyed
            );
        }
        s
    }
}
