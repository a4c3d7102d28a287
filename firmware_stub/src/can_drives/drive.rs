//! One emulated CiA 402 servo drive on the CAN bus: the object dictionary of the shared EDS, NMT with
//! boot-up and heartbeat (CiA 301 §7.2.8), the SDO server of `drivers::canopen::sdo_server`, two RPDOs
//! and two TPDOs configured by SDO (§7.2.2, the mapping rules of §7.5.2.35/36), SYNC (§7.2.5: TPDOs
//! sample at the SYNC, synchronous RPDOs take effect at the SYNC), EMCY (§7.2.7), and the CiA 402
//! state machine with profile position and cyclic synchronous position motion.
//!
//! The drive's position loop is modelled as a first-order lag behind the demand (time constant
//! [`LAG_S`]): the following error (0x60F4) is the demand minus the actual position, and beyond the
//! following error window (0x6065) the drive faults with EMCY 0x8611, as CiA 402-2 §12 describes. A
//! target outside the software position limits (0x607D) faults with 0x8612 (reference limit).
//!
//! The drive's time is the serving loop's clock ([`Timing::Wall`], the `can-drives` process) or its
//! master's SYNCs ([`Timing::Sync`], the simulator's embedded drives): each SYNC then advances it by
//! the communication cycle period (0x1006, CiA 301 §7.5.2.6), the interval its master promised.

use drivers::can::{CanFrame, CanId};
use drivers::canopen::NodeId;
use drivers::canopen::cia402::{self, Mode, State, control, objects, status};
use drivers::canopen::emcy::Emergency;
use drivers::canopen::nmt::{self, NMT_COB, NmtCommand, NmtState};
use drivers::canopen::od::ObjectDictionary;
use drivers::canopen::pdo::{COB_INVALID, Mapped, PdoMapping};
use drivers::canopen::sdo::{self, AbortCode};
use drivers::canopen::sdo_server::{DictionaryStore, ObjectStore, SdoServer};
use drivers::canopen::sync::SYNC_COB;

/// Time constant of the position loop, seconds.
pub const LAG_S: f64 = 0.0015;
/// PDOs per direction the drive has (NrOfRXPDO / NrOfTXPDO of the EDS).
pub const PDOS: u16 = 2;
/// EMCY code of a PDO whose length does not fit its mapping (CiA 301 Table 21).
const EMCY_PDO_LENGTH: u16 = 0x8210;
const EMCY_FOLLOWING_ERROR: u16 = 0x8611;
/// EMCY code of a heartbeat consumer's timeout (CiA 301 Table 21: life guard or heartbeat error).
const EMCY_HEARTBEAT: u16 = 0x8130;
const EMCY_REFERENCE_LIMIT: u16 = 0x8612;

/// What a drive's time is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Timing {
    /// The serving loop's clock: [`Drive::tick`] advances motion and heartbeats.
    Wall,
    /// Driven by SYNC: each SYNC first advances the drive by its communication cycle period
    /// (0x1006, microseconds; no motion while it is 0), heartbeats included, then samples its
    /// TPDOs. What the master sees then depends only on what it sent, never on the host's load,
    /// which is what a reproducible simulation needs.
    Sync,
}

/// Counters of one drive.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriveStats {
    pub syncs: u64,
    /// Synchronous RPDOs applied at a SYNC.
    pub rpdos: u64,
    /// SYNCs in cyclic synchronous position mode with operation enabled and no new target since the
    /// previous SYNC: a missed update of the host.
    pub missed_updates: u64,
    pub tpdos: u64,
}

/// What an SDO write does beyond storing the value.
enum Effect {
    Controlword(u16),
    Fault(u16),
}

/// The drive's dictionary as the SDO server sees it: the CiA 301 rules of PDO configuration and the
/// drive's own checks on top of the dictionary's access and size checks.
struct Access<'a> {
    store: &'a mut DictionaryStore,
    effects: &'a mut Vec<Effect>,
}

fn u32_of(b: &[u8]) -> u32 {
    let mut a = [0u8; 4];
    a[..b.len().min(4)].copy_from_slice(&b[..b.len().min(4)]);
    u32::from_le_bytes(a)
}

impl ObjectStore for Access<'_> {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, AbortCode> {
        self.store.read(index, sub)
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        let comm =
            (0x1400..0x1400 + PDOS).contains(&index) || (0x1800..0x1800 + PDOS).contains(&index);
        let map =
            (0x1600..0x1600 + PDOS).contains(&index) || (0x1A00..0x1A00 + PDOS).contains(&index);
        if comm && sub == 1 {
            // §7.5.2.35: the COB-ID of a valid PDO cannot change; invalidate it first.
            let old = u32_of(self.store.get(index, 1).unwrap_or_default());
            let new = u32_of(data);
            if old & COB_INVALID == 0 && new & COB_INVALID == 0 && (old & 0x7FF) != (new & 0x7FF) {
                return Err(AbortCode::INVALID_VALUE);
            }
        }
        if comm && sub == 2 && !matches!(data.first(), Some(0..=240 | 254 | 255)) {
            return Err(AbortCode::INVALID_VALUE);
        }
        if map {
            let count = self
                .store
                .get(index, 0)
                .and_then(|b| b.first().copied())
                .unwrap_or(0);
            if sub > 0 && count != 0 {
                // §7.5.2.36: entries change only while the count is 0.
                return Err(AbortCode::PARAMETER_INCOMPATIBLE);
            }
            if sub == 0 {
                let n = data.first().copied().unwrap_or(0);
                if n > 8 {
                    return Err(AbortCode::VALUE_TOO_HIGH);
                }
                let entries: Vec<Mapped> = (1..=n)
                    .map(|s| Mapped::from_raw(u32_of(self.store.get(index, s).unwrap_or_default())))
                    .collect();
                let mapping = PdoMapping { entries };
                if mapping.check().is_err() {
                    return Err(AbortCode::PDO_LENGTH);
                }
                if let Err((_, code)) = mapping.mappable(&self.store.od) {
                    return Err(if code == AbortCode::TYPE_LENGTH {
                        AbortCode::NOT_MAPPABLE
                    } else {
                        code
                    });
                }
            }
        }
        if index == objects::MODES_OF_OPERATION
            && data.len() == 1
            && Mode::from_code(data[0] as i8).is_none()
        {
            return Err(AbortCode::INVALID_VALUE);
        }
        self.store.write(index, sub, data)?;
        match index {
            objects::CONTROLWORD => self
                .effects
                .push(Effect::Controlword(u16::from_le_bytes([data[0], data[1]]))),
            0x2001 => {
                let code = u16::from_le_bytes([data[0], data[1]]);
                if code != 0 {
                    self.effects.push(Effect::Fault(code));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// A profile position move in progress.
#[derive(Clone, Copy, Debug)]
struct ProfileMove {
    target: f64,
}

/// One emulated drive.
pub struct Drive {
    pub node: NodeId,
    od: ObjectDictionary,
    store: DictionaryStore,
    sdo: SdoServer,
    nmt: NmtState,
    state: State,
    prev_cw: u16,
    /// Position, counts.
    actual: f64,
    demand: f64,
    /// Velocity of the demand, counts/s.
    velocity: f64,
    profile: Option<ProfileMove>,
    setpoint_ack: bool,
    /// Synchronous RPDOs received since the last SYNC.
    pending: Vec<(PdoMapping, Vec<u8>)>,
    /// Whether a target arrived since the last SYNC (cyclic synchronous position).
    fresh_target: bool,
    tpdo_syncs: [u32; PDOS as usize],
    next_heartbeat: f64,
    booted: bool,
    timing: Timing,
    /// Seconds of SYNC-driven time ([`Timing::Sync`]).
    sync_time: f64,
    /// Sends nothing at all (`--silent-node`): a drive whose CAN transceiver died.
    pub silent: bool,
    pub stats: DriveStats,
    /// The drive's time as last told (the loop's, or its SYNC-driven time).
    now: f64,
    /// When the consumed heartbeat (0x1016:1) was last heard, at the drive's time: watched from
    /// its first heartbeat on (CiA 301 §7.2.8.3.2.2).
    consumed_seen: Option<f64>,
    /// When the drive first entered quick stop (CiA 402 quick stop active), at its time, and its
    /// velocity then, counts/s.
    pub quick_stop_at: Option<(f64, f64)>,
}

fn i32_of(b: Option<&[u8]>) -> i32 {
    b.map_or(0, |b| u32_of(b) as i32)
}

impl Drive {
    pub fn new(node: NodeId, od: ObjectDictionary) -> Self {
        Self {
            node,
            store: DictionaryStore::new(od.clone()),
            od,
            sdo: SdoServer::new(),
            nmt: NmtState::BootUp,
            state: State::NotReadyToSwitchOn,
            prev_cw: 0,
            actual: 0.0,
            demand: 0.0,
            velocity: 0.0,
            profile: None,
            setpoint_ack: false,
            pending: Vec::new(),
            fresh_target: false,
            tpdo_syncs: [0; PDOS as usize],
            next_heartbeat: 0.0,
            booted: false,
            timing: Timing::Wall,
            sync_time: 0.0,
            now: 0.0,
            consumed_seen: None,
            quick_stop_at: None,
            silent: false,
            stats: DriveStats::default(),
        }
    }

    /// The drive with its time driven as `timing` says.
    pub fn with_timing(mut self, timing: Timing) -> Self {
        self.timing = timing;
        self
    }

    /// The drive's time under [`Timing::Sync`]: the cycle periods of the SYNCs it has seen.
    pub fn sync_time(&self) -> f64 {
        self.sync_time
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn nmt(&self) -> NmtState {
        self.nmt
    }

    /// Position actual value, counts.
    pub fn position(&self) -> i32 {
        self.actual.round() as i32
    }

    fn value(&self, index: u16) -> i32 {
        i32_of(self.store.get(index, 0))
    }

    fn send(&self, out: &mut Vec<CanFrame>, frame: CanFrame) {
        if !self.silent {
            out.push(frame);
        }
    }

    /// Latches a fault with EMCY `code` (CiA 402 fault reaction, then fault).
    pub fn fault(&mut self, code: u16, out: &mut Vec<CanFrame>) {
        self.state = State::Fault;
        self.profile = None;
        self.demand = self.actual;
        self.velocity = 0.0;
        self.store.set(objects::ERROR_CODE, 0, &code.to_le_bytes());
        self.store.set(0x1001, 0, &[0x01]);
        let e = Emergency {
            code,
            register: 0x01,
            vendor: [0; 5],
        };
        self.send(out, e.frame(self.node));
        self.publish();
    }

    fn boot(&mut self, now: f64, out: &mut Vec<CanFrame>) {
        self.send(out, NmtState::BootUp.heartbeat(self.node));
        self.nmt = NmtState::PreOperational;
        self.next_heartbeat = now;
        self.tpdo_syncs = [0; PDOS as usize];
        self.pending.clear();
        self.consumed_seen = None;
        self.booted = true;
    }

    fn reset_communication(&mut self) {
        for e in self
            .od
            .entries()
            .filter(|e| (0x1000..0x2000).contains(&e.index))
        {
            self.store.set(e.index, e.sub, &e.default);
        }
    }

    /// A frame from the bus.
    pub fn on_frame(&mut self, frame: &CanFrame, now: f64, out: &mut Vec<CanFrame>) {
        let now = match self.timing {
            Timing::Wall => now,
            Timing::Sync => self.sync_time,
        };
        self.now = now;
        let CanId::Standard(id) = frame.id() else {
            return;
        };
        if frame.is_remote() {
            return;
        }
        let me = u16::from(self.node.get());
        if id == NMT_COB {
            if let Some((cmd, to)) = NmtCommand::decode(frame.data())
                && (to == 0 || to == self.node.get())
            {
                self.nmt_command(cmd, now, out);
            }
            return;
        }
        let (consumed, _) = self.consumer();
        if consumed != 0 && u16::from(consumed) + nmt::HEARTBEAT_BASE == id {
            self.consumed_seen = Some(now);
        }
        if self.nmt == NmtState::Stopped || !self.booted {
            return;
        }
        if id == sdo::RX_BASE + me {
            let mut effects = Vec::new();
            let answer = self.sdo.handle(
                frame.data(),
                &mut Access {
                    store: &mut self.store,
                    effects: &mut effects,
                },
            );
            for e in effects {
                match e {
                    Effect::Controlword(cw) => self.controlword(cw, out),
                    Effect::Fault(code) => self.fault(code, out),
                }
            }
            if let Some(a) = answer {
                self.send(
                    out,
                    CanFrame::new(CanId::Standard(sdo::TX_BASE + me), &a).expect("8 bytes"),
                );
            }
            return;
        }
        if self.nmt != NmtState::Operational {
            return;
        }
        if id == SYNC_COB {
            self.on_sync(out);
            return;
        }
        for n in 0..PDOS {
            let cob = u32_of(self.store.get(0x1400 + n, 1).unwrap_or_default());
            if cob & COB_INVALID != 0 || (cob & 0x7FF) as u16 != id {
                continue;
            }
            let mapping = self.mapping(0x1600 + n);
            if mapping.unpack(frame.data()).is_err() {
                self.send(
                    out,
                    Emergency {
                        code: EMCY_PDO_LENGTH,
                        register: 0x11,
                        vendor: [0; 5],
                    }
                    .frame(self.node),
                );
                return;
            }
            let transmission = self.store.get(0x1400 + n, 2).map_or(255, |b| b[0]);
            if transmission <= 240 {
                self.pending.push((mapping, frame.data().to_vec()));
            } else {
                self.apply_rpdo(&mapping, frame.data(), out);
            }
        }
    }

    fn mapping(&self, index: u16) -> PdoMapping {
        let count = self.store.get(index, 0).map_or(0, |b| b[0]);
        PdoMapping {
            entries: (1..=count)
                .map(|s| Mapped::from_raw(u32_of(self.store.get(index, s).unwrap_or_default())))
                .collect(),
        }
    }

    fn apply_rpdo(&mut self, mapping: &PdoMapping, data: &[u8], out: &mut Vec<CanFrame>) {
        let Ok(parts) = mapping.unpack(data) else {
            return;
        };
        for (m, bytes) in parts {
            self.store.set(m.index, m.sub, bytes);
            match m.index {
                objects::CONTROLWORD => {
                    self.controlword(u16::from_le_bytes([bytes[0], bytes[1]]), out)
                }
                objects::TARGET_POSITION => self.fresh_target = true,
                _ => {}
            }
        }
    }

    fn nmt_command(&mut self, cmd: NmtCommand, now: f64, out: &mut Vec<CanFrame>) {
        match cmd {
            NmtCommand::ResetNode => {
                self.store = DictionaryStore::new(self.od.clone());
                self.sdo = SdoServer::new();
                self.state = State::SwitchOnDisabled;
                self.prev_cw = 0;
                self.demand = self.actual;
                self.profile = None;
                self.boot(now, out);
            }
            NmtCommand::ResetCommunication => {
                self.reset_communication();
                self.sdo = SdoServer::new();
                self.boot(now, out);
            }
            _ if self.booted => self.nmt = cmd.next_state(),
            _ => {}
        }
        self.publish();
    }

    fn mode(&self) -> Option<Mode> {
        self.store
            .get(objects::MODES_OF_OPERATION, 0)
            .and_then(|b| Mode::from_code(b[0] as i8))
    }

    fn controlword(&mut self, cw: u16, out: &mut Vec<CanFrame>) {
        let before = self.state;
        if let Some(cmd) = cia402::decode_command(cw, self.prev_cw) {
            self.state = cia402::transition(self.state, cmd);
        }
        if self.state == State::QuickStopActive && before != State::QuickStopActive {
            self.quick_stop_at.get_or_insert((self.now, self.velocity));
        }
        if before == State::Fault && self.state != State::Fault {
            self.store.set(objects::ERROR_CODE, 0, &[0, 0]);
            self.store.set(0x1001, 0, &[0]);
            let reset = Emergency {
                code: 0,
                register: 0,
                vendor: [0; 5],
            };
            self.send(out, reset.frame(self.node));
        }
        if !self.state.powered() {
            self.demand = self.actual;
            self.velocity = 0.0;
            self.profile = None;
        }
        if self.state == State::OperationEnabled && before != State::OperationEnabled {
            // Hold where the motor is; a cyclic target is taken from the next SYNC on.
            self.demand = self.actual;
            self.store.set(
                objects::TARGET_POSITION,
                0,
                &(self.actual.round() as i32).to_le_bytes(),
            );
        }
        let rising = cw & control::NEW_SET_POINT != 0 && self.prev_cw & control::NEW_SET_POINT == 0;
        if self.state == State::OperationEnabled && self.mode() == Some(Mode::ProfilePosition) {
            if rising {
                let mut target = f64::from(self.value(objects::TARGET_POSITION));
                if cw & control::RELATIVE != 0 {
                    target += self.demand;
                }
                if self.within_limits(target) {
                    self.profile = Some(ProfileMove { target });
                    self.setpoint_ack = true;
                } else {
                    self.fault(EMCY_REFERENCE_LIMIT, out);
                }
            }
            if cw & control::NEW_SET_POINT == 0 {
                self.setpoint_ack = false;
            }
        }
        self.prev_cw = cw;
        self.publish();
    }

    fn within_limits(&self, target: f64) -> bool {
        let lo = i32_of(self.store.get(objects::SOFTWARE_POSITION_LIMIT, 1));
        let hi = i32_of(self.store.get(objects::SOFTWARE_POSITION_LIMIT, 2));
        (f64::from(lo)..=f64::from(hi)).contains(&target)
    }

    fn on_sync(&mut self, out: &mut Vec<CanFrame>) {
        self.stats.syncs += 1;
        if self.timing == Timing::Sync {
            // The period since the previous SYNC passes first: what the TPDOs sample is where the
            // drive got to on the previous set-point.
            let period = f64::from(u32_of(self.store.get(0x1006, 0).unwrap_or_default())) * 1e-6;
            self.sync_time += period;
            self.now = self.sync_time;
            self.heartbeat(self.sync_time, out);
            self.motion(period, out);
        }
        // TPDOs sample the values at the SYNC (§7.2.2.2).
        for n in 0..PDOS {
            let cob = u32_of(self.store.get(0x1800 + n, 1).unwrap_or_default());
            let transmission = self.store.get(0x1800 + n, 2).map_or(255, |b| b[0]);
            if cob & COB_INVALID != 0 || transmission > 240 {
                continue;
            }
            let k = &mut self.tpdo_syncs[n as usize];
            *k += 1;
            if *k < u32::from(transmission.max(1)) {
                continue;
            }
            *k = 0;
            let mapping = self.mapping(0x1A00 + n);
            let values: Vec<&[u8]> = mapping
                .entries
                .iter()
                .map(|m| self.store.get(m.index, m.sub).unwrap_or_default())
                .collect();
            if let Ok(data) = mapping.pack(&values)
                && let Ok(f) = CanFrame::new(CanId::Standard((cob & 0x7FF) as u16), &data)
            {
                self.stats.tpdos += 1;
                self.send(out, f);
            }
        }
        // Synchronous RPDOs take effect at the SYNC.
        let pending = std::mem::take(&mut self.pending);
        for (mapping, data) in &pending {
            self.stats.rpdos += 1;
            self.apply_rpdo(mapping, data, out);
        }
        if self.state == State::OperationEnabled
            && self.mode() == Some(Mode::CyclicSynchronousPosition)
        {
            if !std::mem::take(&mut self.fresh_target) {
                self.stats.missed_updates += 1;
            }
            let target = f64::from(self.value(objects::TARGET_POSITION));
            if self.within_limits(target) {
                self.demand = target;
            } else {
                self.fault(EMCY_REFERENCE_LIMIT, out);
            }
        }
        self.publish();
    }

    /// Advances the drive by `dt` seconds at time `now`: boot, heartbeat, motion, following error.
    /// Under [`Timing::Sync`] only the boot and the heartbeat due at the drive's own time: the
    /// SYNCs move it.
    pub fn tick(&mut self, now: f64, dt: f64, out: &mut Vec<CanFrame>) {
        let now = match self.timing {
            Timing::Wall => now,
            Timing::Sync => self.sync_time,
        };
        if !self.booted {
            self.state = State::SwitchOnDisabled;
            self.boot(now, out);
        }
        self.heartbeat(now, out);
        if self.timing == Timing::Wall {
            self.motion(dt, out);
        }
        self.publish();
    }

    /// The consumed heartbeat: its node id (0: none) and consumer time, seconds.
    fn consumer(&self) -> (u8, f64) {
        let v = u32_of(self.store.get(0x1016, 1).unwrap_or_default());
        (((v >> 16) & 0x7F) as u8, f64::from(v & 0xFFFF) * 1e-3)
    }

    /// A consumed heartbeat overdue is a communication fault: the drive faults (its fault reaction
    /// stops the motor) with EMCY 0x8130, and watches again from the next heartbeat.
    fn consume(&mut self, now: f64, out: &mut Vec<CanFrame>) {
        let (node, timeout) = self.consumer();
        if node == 0 || timeout <= 0.0 {
            return;
        }
        if let Some(seen) = self.consumed_seen
            && now - seen > timeout
        {
            self.consumed_seen = None;
            if self.state.powered() {
                self.fault(EMCY_HEARTBEAT, out);
            }
        }
    }

    fn heartbeat(&mut self, now: f64, out: &mut Vec<CanFrame>) {
        self.consume(now, out);
        let hb_ms = self
            .store
            .get(0x1017, 0)
            .map_or(0, |b| u16::from_le_bytes([b[0], b[1]]));
        if hb_ms > 0 && now >= self.next_heartbeat {
            self.send(out, self.nmt.heartbeat(self.node));
            let period = f64::from(hb_ms) * 1e-3;
            self.next_heartbeat = (self.next_heartbeat + period).max(now);
        }
    }

    fn motion(&mut self, dt: f64, out: &mut Vec<CanFrame>) {
        if dt <= 0.0 {
            return;
        }
        match self.state {
            State::OperationEnabled if self.mode() == Some(Mode::ProfilePosition) => {
                if let Some(p) = self.profile {
                    let vmax = f64::from(self.value(objects::PROFILE_VELOCITY) as u32).max(1.0);
                    let acc = f64::from(self.value(objects::PROFILE_ACCELERATION) as u32).max(1.0);
                    let dec = f64::from(self.value(objects::PROFILE_DECELERATION) as u32).max(1.0);
                    self.ramp_to(p.target, vmax, acc, dec, dt);
                    if self.demand == p.target {
                        self.profile = None;
                    }
                }
            }
            State::QuickStopActive => {
                let dec = f64::from(self.value(objects::QUICK_STOP_DECELERATION) as u32).max(1.0);
                let dv = dec * dt;
                if self.velocity.abs() <= dv {
                    self.velocity = 0.0;
                    // Quick stop option code 2: stop, then switch on disabled (transition 12).
                    self.state = State::SwitchOnDisabled;
                } else {
                    self.velocity -= dv * self.velocity.signum();
                    self.demand += self.velocity * dt;
                }
            }
            _ => {}
        }
        let before = self.actual;
        if self.state.powered() {
            self.actual += (self.demand - self.actual) * (1.0 - (-dt / LAG_S).exp());
        }
        if self.state == State::OperationEnabled
            && self.mode() == Some(Mode::CyclicSynchronousPosition)
        {
            self.velocity = (self.actual - before) / dt;
        }
        let window = self.value(objects::FOLLOWING_ERROR_WINDOW) as u32;
        if self.state == State::OperationEnabled
            && (self.demand - self.actual).abs() > f64::from(window)
        {
            self.fault(EMCY_FOLLOWING_ERROR, out);
        }
    }

    /// One step of a trapezoidal profile toward `target`.
    fn ramp_to(&mut self, target: f64, vmax: f64, acc: f64, dec: f64, dt: f64) {
        let dist = target - self.demand;
        let want = dist.signum() * vmax.min((2.0 * dec * dist.abs()).sqrt());
        let dv = if want.abs() > self.velocity.abs() {
            acc
        } else {
            dec
        } * dt;
        self.velocity += (want - self.velocity).clamp(-dv, dv);
        let step = self.velocity * dt;
        if step.abs() >= dist.abs() || (dist.abs() < 0.5 && self.velocity.abs() < dec * dt) {
            self.demand = target;
            self.velocity = 0.0;
        } else {
            self.demand += step;
        }
    }

    /// Writes the actual values and the statusword into the dictionary.
    fn publish(&mut self) {
        let mut sw = self.state.statusword_bits() | status::REMOTE;
        let mode = self.mode();
        match mode {
            Some(Mode::ProfilePosition) => {
                if self.setpoint_ack {
                    sw |= status::OMS_12;
                }
                if self.profile.is_none() && (self.actual - self.demand).abs() < 0.5 {
                    sw |= status::TARGET_REACHED;
                }
            }
            Some(Mode::CyclicSynchronousPosition) if self.state == State::OperationEnabled => {
                sw |= status::OMS_12;
            }
            _ => {}
        }
        let fe = self.demand - self.actual;
        let window = self.value(objects::FOLLOWING_ERROR_WINDOW) as u32;
        if fe.abs() > f64::from(window) {
            sw |= status::FOLLOWING_ERROR;
        }
        let code = mode.map_or(0, Mode::code);
        let velocity = if self.state.powered() {
            self.velocity
        } else {
            0.0
        };
        let s = &mut self.store;
        s.set(objects::STATUSWORD, 0, &sw.to_le_bytes());
        s.set(objects::MODES_OF_OPERATION_DISPLAY, 0, &[code as u8]);
        s.set(
            objects::POSITION_DEMAND,
            0,
            &(self.demand.round() as i32).to_le_bytes(),
        );
        s.set(
            objects::POSITION_ACTUAL,
            0,
            &(self.actual.round() as i32).to_le_bytes(),
        );
        s.set(
            objects::VELOCITY_ACTUAL,
            0,
            &(velocity.round() as i32).to_le_bytes(),
        );
        s.set(
            objects::FOLLOWING_ERROR_ACTUAL,
            0,
            &(fe.round() as i32).to_le_bytes(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can_drives::DEFAULT_EDS;
    use drivers::canopen::eds;
    use drivers::canopen::emcy::EMCY_BASE;

    /// The heartbeat of the master, node 127, as the drive hears it.
    fn master_heartbeat() -> CanFrame {
        NmtState::Operational.heartbeat(NodeId::new(127).unwrap())
    }

    fn emergencies(out: &[CanFrame], node: NodeId) -> Vec<u16> {
        out.iter()
            .filter(|f| f.id() == CanId::Standard(EMCY_BASE + u16::from(node.get())))
            .map(|f| Emergency::decode(f.data()).unwrap().code)
            .collect()
    }

    #[test]
    fn a_drive_that_loses_the_masters_heartbeat_faults_with_emcy_8130() {
        let n = NodeId::new(3).unwrap();
        let mut d = Drive::new(n, eds::read(std::path::Path::new(DEFAULT_EDS), n).unwrap());
        let mut out = Vec::new();
        d.tick(0.0, 0.0, &mut out);
        // Consumer of node 127 within 150 ms, as CanArm configures it.
        d.store
            .set(0x1016, 1, &((127u32 << 16) | 150).to_le_bytes());
        for cw in [
            control::SHUTDOWN,
            control::SWITCH_ON,
            control::ENABLE_OPERATION,
        ] {
            d.controlword(cw, &mut out);
        }
        assert_eq!(d.state(), State::OperationEnabled);
        // Not watched before the first heartbeat: a master that has not started yet is no fault.
        let mut t = 0.0;
        while t < 1.0 {
            t += 0.01;
            d.tick(t, 0.01, &mut out);
        }
        assert_eq!(d.state(), State::OperationEnabled);
        // Heard every 100 ms: no fault.
        let mut next = t;
        while t < 2.0 {
            if t >= next {
                d.on_frame(&master_heartbeat(), t, &mut out);
                next += 0.1;
            }
            t += 0.01;
            d.tick(t, 0.01, &mut out);
        }
        assert_eq!(d.state(), State::OperationEnabled);
        assert!(emergencies(&out, n).is_empty());
        // Silent master: within the consumer time still enabled, after it a fault with 0x8130.
        let last = next - 0.1;
        while t < last + 0.14 {
            t += 0.01;
            d.tick(t, 0.01, &mut out);
        }
        assert_eq!(d.state(), State::OperationEnabled, "at {t}, heard {last}");
        while t < last + 0.16 {
            t += 0.01;
            d.tick(t, 0.01, &mut out);
        }
        assert_eq!(d.state(), State::Fault);
        assert_eq!(emergencies(&out, n), vec![EMCY_HEARTBEAT]);
        // One fault, not one a tick: watched again only from the next heartbeat.
        for _ in 0..50 {
            t += 0.01;
            d.tick(t, 0.01, &mut out);
        }
        assert_eq!(emergencies(&out, n), vec![EMCY_HEARTBEAT]);
    }
}
