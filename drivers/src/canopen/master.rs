//! The CANopen master on one bus: NMT, the SDO client, PDO configuration and exchange, SYNC, and the
//! consumers of heartbeats and emergencies (CiA 301 §7.2).
//!
//! The master is single-threaded and owns the bus. While it waits for an SDO answer it keeps
//! dispatching every other frame (heartbeats, emergencies, TPDOs), so that a long configuration does
//! not blind it to a drive that falls silent or reports a fault. Every error names the node and the
//! object (with its name when the node's dictionary is known).

use super::NodeId;
use super::emcy::{EMCY_BASE, Emergency};
use super::heartbeat::HeartbeatMonitor;
use super::nmt::{HEARTBEAT_BASE, NmtCommand, NmtState};
use super::od::{ObjectAddress, ObjectDictionary};
use super::pdo::{Direction, Mapped, PdoConfig, PdoError, PdoMapping};
use super::sdo::{self, AbortCode, Initiate, SdoRequest, SdoResponse, Segment};
use super::sync::SyncCounter;
use crate::can::{CanBus, CanError, CanEvent, CanFrame, CanId};
use crate::clock::Clock;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The largest object this client uploads: more is aborted (0x05040005, out of memory), so that a
/// server that never ends a segmented upload cannot grow the master's memory.
pub const MAX_SDO_BYTES: usize = 64 * 1024;

/// Timing of the master.
#[derive(Clone, Copy, Debug)]
pub struct MasterConfig {
    /// How long one SDO request waits for its answer.
    pub sdo_timeout: Duration,
    /// Heartbeat consumer time, seconds.
    pub heartbeat_timeout_s: f64,
    /// SYNC counter overflow value (object 0x1019), `None` for plain SYNCs.
    pub sync_overflow: Option<u8>,
}

impl Default for MasterConfig {
    fn default() -> Self {
        Self {
            sdo_timeout: Duration::from_millis(500),
            heartbeat_timeout_s: 0.25,
            sync_overflow: None,
        }
    }
}

/// Why an SDO transfer failed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SdoFailure {
    /// The server aborted.
    Aborted(AbortCode),
    /// No answer within the timeout (the client aborted with 0x05040000).
    Timeout(Duration),
    /// The server broke the protocol (the client aborted with the code named).
    Protocol(String),
}

impl fmt::Display for SdoFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SdoFailure::Aborted(code) => write!(f, "{code}"),
            SdoFailure::Timeout(t) => write!(f, "no SDO answer within {t:?}"),
            SdoFailure::Protocol(why) => write!(f, "SDO protocol error: {why}"),
        }
    }
}

/// Errors of the master.
#[derive(Debug, thiserror::Error)]
pub enum MasterError {
    #[error(transparent)]
    Bus(#[from] CanError),
    #[error("{node}, object {object}: {failure}")]
    Sdo {
        node: NodeId,
        object: String,
        failure: SdoFailure,
    },
    #[error("{node}, object {object}: {got} bytes where {want} were expected")]
    Size {
        node: NodeId,
        object: String,
        got: usize,
        want: usize,
    },
    #[error("{node}, PDO 0x{cob:03X}: {source}")]
    Pdo {
        node: NodeId,
        cob: u16,
        source: PdoError,
    },
    #[error("{node}: {message}")]
    Drive { node: NodeId, message: String },
    #[error("heartbeat lost: {}", list(.nodes))]
    HeartbeatLost { nodes: Vec<NodeId> },
}

fn list(nodes: &[NodeId]) -> String {
    nodes
        .iter()
        .map(|n| n.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A fixed-size value as an SDO carries it (little-endian).
pub trait SdoValue: Sized + Copy {
    const SIZE: usize;
    fn to_bytes(self) -> Vec<u8>;
    fn from_bytes(b: &[u8]) -> Self;
}

macro_rules! sdo_value {
    ($($t:ty),*) => {$(
        impl SdoValue for $t {
            const SIZE: usize = std::mem::size_of::<$t>();
            fn to_bytes(self) -> Vec<u8> {
                self.to_le_bytes().to_vec()
            }
            fn from_bytes(b: &[u8]) -> Self {
                let mut a = [0u8; std::mem::size_of::<$t>()];
                a.copy_from_slice(b);
                <$t>::from_le_bytes(a)
            }
        }
    )*};
}
sdo_value!(u8, u16, u32, i8, i16, i32);

/// The identity object 0x1018.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Identity {
    pub vendor: u32,
    pub product: u32,
    pub revision: u32,
    pub serial: u32,
}

/// Traffic counters, for bus load and health.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct MasterStats {
    pub frames_sent: u64,
    pub frames_received: u64,
    /// Bits on the wire of every frame seen (sent and received), worst-case stuffing.
    pub wire_bits: u64,
    pub syncs: u64,
    pub tpdos: u64,
    /// Received PDOs that did not fit their mapping.
    pub pdo_errors: u64,
    pub bus_errors: u64,
    pub emergencies: u64,
}

/// The latest TPDO values of one node.
#[derive(Clone, Debug, Default)]
struct NodeValues {
    values: BTreeMap<ObjectAddress, Vec<u8>>,
    /// TPDOs received from the node.
    received: u64,
}

/// A CANopen master.
pub struct Master<B: CanBus> {
    bus: B,
    config: MasterConfig,
    heartbeats: HeartbeatMonitor,
    dictionaries: HashMap<NodeId, ObjectDictionary>,
    /// TPDOs by COB-ID: the node, the PDO number, the mapping.
    tpdos: HashMap<u16, (NodeId, u8, Vec<Mapped>)>,
    rpdos: HashMap<(NodeId, u8), PdoConfig>,
    values: HashMap<NodeId, NodeValues>,
    emergencies: VecDeque<(NodeId, Emergency)>,
    errors: VecDeque<PdoErrorRecord>,
    sync: SyncCounter,
    stats: MasterStats,
}

/// A received PDO that did not fit its mapping, kept for the caller.
#[derive(Debug)]
struct PdoErrorRecord {
    node: NodeId,
    cob: u16,
    source: PdoError,
}

/// At most this many unread emergencies and PDO errors are kept (the oldest are dropped).
const KEEP: usize = 256;

impl<B: CanBus> Master<B> {
    pub fn new(bus: B, config: MasterConfig, clock: Arc<dyn Clock>) -> Self {
        Self {
            bus,
            config,
            heartbeats: HeartbeatMonitor::new(clock, config.heartbeat_timeout_s),
            dictionaries: HashMap::new(),
            tpdos: HashMap::new(),
            rpdos: HashMap::new(),
            values: HashMap::new(),
            emergencies: VecDeque::new(),
            errors: VecDeque::new(),
            sync: SyncCounter::new(config.sync_overflow),
            stats: MasterStats::default(),
        }
    }

    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus controller's fault-confinement state, as the bus reports it.
    pub fn bus_state(&mut self) -> Result<crate::can::BusState, MasterError> {
        Ok(self.bus.state()?)
    }

    pub fn stats(&self) -> MasterStats {
        self.stats
    }

    /// Names objects of `node` in messages from its dictionary.
    pub fn set_dictionary(&mut self, node: NodeId, od: ObjectDictionary) {
        self.dictionaries.insert(node, od);
    }

    pub fn dictionary(&self, node: NodeId) -> Option<&ObjectDictionary> {
        self.dictionaries.get(&node)
    }

    fn describe(&self, node: NodeId, index: u16, sub: u8) -> String {
        match self.dictionaries.get(&node) {
            Some(od) => od.describe(index, sub),
            None => ObjectAddress { index, sub }.to_string(),
        }
    }

    /// Sends one frame, counting it.
    pub fn send(&mut self, frame: &CanFrame) -> Result<(), MasterError> {
        self.bus.send(frame)?;
        self.stats.frames_sent += 1;
        self.stats.wire_bits += u64::from(frame.wire_bits());
        Ok(())
    }

    /// An NMT command to one node or, with `None`, to all.
    pub fn nmt(&mut self, cmd: NmtCommand, node: Option<NodeId>) -> Result<(), MasterError> {
        self.send(&cmd.frame(node))
    }

    /// One SYNC.
    pub fn sync(&mut self) -> Result<(), MasterError> {
        let f = self.sync.next_frame();
        self.send(&f)?;
        self.stats.syncs += 1;
        Ok(())
    }

    /// Starts watching `node`'s heartbeat (its consumer time counts from now).
    pub fn watch_heartbeat(&mut self, node: NodeId) {
        self.heartbeats.watch(node);
    }

    /// The NMT state `node` last reported by heartbeat or boot-up.
    pub fn nmt_state(&self, node: NodeId) -> Option<NmtState> {
        self.heartbeats.state(node)
    }

    /// Watched nodes whose heartbeat is overdue.
    pub fn lost_nodes(&self) -> Vec<NodeId> {
        self.heartbeats.lost()
    }

    /// Emergencies received since the last call.
    pub fn take_emergencies(&mut self) -> Vec<(NodeId, Emergency)> {
        self.emergencies.drain(..).collect()
    }

    /// The first PDO received since the last call that did not fit its mapping, as an error.
    pub fn take_pdo_error(&mut self) -> Option<MasterError> {
        self.errors.pop_front().map(|r| MasterError::Pdo {
            node: r.node,
            cob: r.cob,
            source: r.source,
        })
    }

    /// The latest value of `index:sub` that a TPDO of `node` carried.
    pub fn tpdo_value(&self, node: NodeId, index: u16, sub: u8) -> Option<&[u8]> {
        self.values
            .get(&node)
            .and_then(|v| v.values.get(&ObjectAddress { index, sub }))
            .map(Vec::as_slice)
    }

    /// TPDOs received from `node`.
    pub fn tpdos_received(&self, node: NodeId) -> u64 {
        self.values.get(&node).map_or(0, |v| v.received)
    }

    /// Handles what arrives within `timeout`; returns after the first event or the timeout.
    pub fn poll(&mut self, timeout: Duration) -> Result<bool, MasterError> {
        match self.bus.receive(timeout)? {
            Some(event) => {
                self.dispatch(event);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    /// Handles everything that arrives until `deadline`.
    pub fn process_until(&mut self, deadline: Instant) -> Result<(), MasterError> {
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(());
            }
            self.poll(deadline - now)?;
        }
    }

    fn count_received(&mut self, frame: &CanFrame) {
        self.stats.frames_received += 1;
        self.stats.wire_bits += u64::from(frame.wire_bits());
    }

    /// Routes one received event to the consumer it is for.
    fn dispatch(&mut self, event: CanEvent) {
        let frame = match event {
            CanEvent::Frame { frame, .. } => frame,
            CanEvent::Error(_) => {
                self.stats.bus_errors += 1;
                return;
            }
        };
        self.count_received(&frame);
        let CanId::Standard(id) = frame.id() else {
            return;
        };
        if let Some((node, _, entries)) = self.tpdos.get(&id) {
            let node = *node;
            let mapping = PdoMapping {
                entries: entries.clone(),
            };
            match mapping.unpack(frame.data()) {
                Ok(parts) => {
                    let v = self.values.entry(node).or_default();
                    for (m, bytes) in parts {
                        v.values.insert(
                            ObjectAddress {
                                index: m.index,
                                sub: m.sub,
                            },
                            bytes.to_vec(),
                        );
                    }
                    v.received += 1;
                    self.stats.tpdos += 1;
                }
                Err(source) => {
                    self.stats.pdo_errors += 1;
                    if self.errors.len() == KEEP {
                        self.errors.pop_front();
                    }
                    self.errors.push_back(PdoErrorRecord {
                        node,
                        cob: id,
                        source,
                    });
                }
            }
            return;
        }
        let node = |base: u16| {
            id.checked_sub(base)
                .and_then(|n| u8::try_from(n).ok())
                .and_then(|n| NodeId::new(n).ok())
        };
        if (HEARTBEAT_BASE + 1..=HEARTBEAT_BASE + 127).contains(&id) {
            if let (Some(n), Some(state)) = (
                node(HEARTBEAT_BASE),
                frame.data().first().and_then(|b| NmtState::from_code(*b)),
            ) {
                self.heartbeats.seen(n, state);
            }
        } else if (EMCY_BASE + 1..=EMCY_BASE + 127).contains(&id)
            && let (Some(n), Ok(e)) = (node(EMCY_BASE), Emergency::decode(frame.data()))
        {
            self.stats.emergencies += 1;
            if self.emergencies.len() == KEEP {
                self.emergencies.pop_front();
            }
            self.emergencies.push_back((n, e));
        }
    }

    fn sdo_error(&self, node: NodeId, index: u16, sub: u8, failure: SdoFailure) -> MasterError {
        MasterError::Sdo {
            node,
            object: self.describe(node, index, sub),
            failure,
        }
    }

    fn sdo_send(&mut self, node: NodeId, req: SdoRequest) -> Result<(), MasterError> {
        let f = CanFrame::new(
            CanId::Standard(sdo::RX_BASE + u16::from(node.get())),
            &req.encode(),
        )?;
        self.send(&f)
    }

    /// Aborts the transfer on the server's side too, and returns the error.
    fn sdo_fail(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        code: AbortCode,
        failure: SdoFailure,
    ) -> MasterError {
        if let Err(e) = self.sdo_send(node, SdoRequest::Abort { index, sub, code }) {
            return e;
        }
        self.sdo_error(node, index, sub, failure)
    }

    /// The next SDO answer of `node`, dispatching everything else meanwhile.
    fn sdo_wait(&mut self, node: NodeId, index: u16, sub: u8) -> Result<SdoResponse, MasterError> {
        let timeout = self.config.sdo_timeout;
        let deadline = Instant::now() + timeout;
        let cob = sdo::TX_BASE + u16::from(node.get());
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Err(self.sdo_fail(
                    node,
                    index,
                    sub,
                    AbortCode::TIMEOUT,
                    SdoFailure::Timeout(timeout),
                ));
            }
            match self.bus.receive(deadline - now)? {
                Some(CanEvent::Frame { frame, .. }) if frame.id() == CanId::Standard(cob) => {
                    self.count_received(&frame);
                    return match SdoResponse::decode(frame.data()) {
                        Ok(SdoResponse::Abort { code, .. }) => {
                            Err(self.sdo_error(node, index, sub, SdoFailure::Aborted(code)))
                        }
                        Ok(r) => Ok(r),
                        Err(e) => Err(self.sdo_fail(
                            node,
                            index,
                            sub,
                            AbortCode::COMMAND_SPECIFIER,
                            SdoFailure::Protocol(e.to_string()),
                        )),
                    };
                }
                Some(event) => self.dispatch(event),
                None => {}
            }
        }
    }

    fn unexpected(&mut self, node: NodeId, index: u16, sub: u8, r: SdoResponse) -> MasterError {
        self.sdo_fail(
            node,
            index,
            sub,
            AbortCode::COMMAND_SPECIFIER,
            SdoFailure::Protocol(format!("unexpected answer {r:?}")),
        )
    }

    /// SDO upload (read) of `index:sub` from `node`, expedited or segmented as the server chooses.
    pub fn upload(&mut self, node: NodeId, index: u16, sub: u8) -> Result<Vec<u8>, MasterError> {
        self.sdo_send(node, SdoRequest::InitiateUpload { index, sub })?;
        let size = match self.sdo_wait(node, index, sub)? {
            SdoResponse::InitiateUpload {
                index: i,
                sub: s,
                initiate,
            } if i == index && s == sub => match initiate {
                Initiate::Expedited { data, len } => return Ok(data[..usize::from(len)].to_vec()),
                Initiate::Segmented { size } => size,
            },
            other => return Err(self.unexpected(node, index, sub, other)),
        };
        if size.is_some_and(|s| s as usize > MAX_SDO_BYTES) {
            return Err(self.sdo_fail(
                node,
                index,
                sub,
                AbortCode::OUT_OF_MEMORY,
                SdoFailure::Protocol(format!(
                    "object of {} bytes: at most {MAX_SDO_BYTES}",
                    size.unwrap_or(0)
                )),
            ));
        }
        let mut data = Vec::new();
        let mut toggle = false;
        loop {
            self.sdo_send(node, SdoRequest::UploadSegment { toggle })?;
            match self.sdo_wait(node, index, sub)? {
                SdoResponse::UploadSegment {
                    toggle: t,
                    last,
                    segment,
                } => {
                    if t != toggle {
                        return Err(self.sdo_fail(
                            node,
                            index,
                            sub,
                            AbortCode::TOGGLE_BIT,
                            SdoFailure::Protocol("toggle bit not alternated".into()),
                        ));
                    }
                    data.extend_from_slice(segment.bytes());
                    if data.len() > MAX_SDO_BYTES {
                        return Err(self.sdo_fail(
                            node,
                            index,
                            sub,
                            AbortCode::OUT_OF_MEMORY,
                            SdoFailure::Protocol(format!("more than {MAX_SDO_BYTES} bytes")),
                        ));
                    }
                    if last {
                        break;
                    }
                    toggle = !toggle;
                }
                other => return Err(self.unexpected(node, index, sub, other)),
            }
        }
        if let Some(size) = size
            && size as usize != data.len()
        {
            return Err(self.sdo_error(
                node,
                index,
                sub,
                SdoFailure::Protocol(format!(
                    "{} bytes uploaded where {size} were announced",
                    data.len()
                )),
            ));
        }
        Ok(data)
    }

    /// SDO download (write) of `data` to `index:sub` of `node`: expedited up to 4 bytes, else
    /// segmented with the size indicated.
    pub fn download(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), MasterError> {
        let initiate = Initiate::for_data(data);
        self.sdo_send(
            node,
            SdoRequest::InitiateDownload {
                index,
                sub,
                initiate,
            },
        )?;
        match self.sdo_wait(node, index, sub)? {
            SdoResponse::InitiateDownload { index: i, sub: s } if i == index && s == sub => {}
            other => return Err(self.unexpected(node, index, sub, other)),
        }
        if matches!(initiate, Initiate::Expedited { .. }) {
            return Ok(());
        }
        let mut toggle = false;
        // An empty value is one empty last segment.
        let chunks: Vec<&[u8]> = if data.is_empty() {
            vec![&[]]
        } else {
            data.chunks(7).collect()
        };
        for (i, chunk) in chunks.iter().enumerate() {
            let last = i + 1 == chunks.len();
            self.sdo_send(
                node,
                SdoRequest::DownloadSegment {
                    toggle,
                    last,
                    segment: Segment::new(chunk),
                },
            )?;
            match self.sdo_wait(node, index, sub)? {
                SdoResponse::DownloadSegment { toggle: t } if t == toggle => {}
                SdoResponse::DownloadSegment { .. } => {
                    return Err(self.sdo_fail(
                        node,
                        index,
                        sub,
                        AbortCode::TOGGLE_BIT,
                        SdoFailure::Protocol("toggle bit not alternated".into()),
                    ));
                }
                other => return Err(self.unexpected(node, index, sub, other)),
            }
            toggle = !toggle;
        }
        Ok(())
    }

    /// A typed upload; a value of the wrong size is an error naming the object.
    pub fn read<T: SdoValue>(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
    ) -> Result<T, MasterError> {
        let b = self.upload(node, index, sub)?;
        if b.len() != T::SIZE {
            return Err(MasterError::Size {
                node,
                object: self.describe(node, index, sub),
                got: b.len(),
                want: T::SIZE,
            });
        }
        Ok(T::from_bytes(&b))
    }

    pub fn write<T: SdoValue>(
        &mut self,
        node: NodeId,
        index: u16,
        sub: u8,
        value: T,
    ) -> Result<(), MasterError> {
        self.download(node, index, sub, &value.to_bytes())
    }

    /// The identity object of `node`.
    pub fn identity(&mut self, node: NodeId) -> Result<Identity, MasterError> {
        Ok(Identity {
            vendor: self.read(node, 0x1018, 1)?,
            product: self.read(node, 0x1018, 2)?,
            revision: self.read(node, 0x1018, 3)?,
            serial: self.read(node, 0x1018, 4)?,
        })
    }

    /// Configures one PDO of `node` by SDO, checking the mapping against the node's dictionary first
    /// when it is known; TPDOs are then decoded on arrival, RPDOs sent with [`Master::send_rpdo`].
    pub fn configure_pdo(&mut self, node: NodeId, config: PdoConfig) -> Result<(), MasterError> {
        config.mapping.check().map_err(|source| MasterError::Pdo {
            node,
            cob: config.cob_id,
            source,
        })?;
        if let Some(od) = self.dictionaries.get(&node)
            && let Err((m, code)) = config.mapping.mappable(od)
        {
            return Err(self.sdo_error(node, m.index, m.sub, SdoFailure::Aborted(code)));
        }
        for (index, sub, data) in config.writes() {
            self.download(node, index, sub, &data)?;
        }
        match config.direction {
            Direction::Tx => {
                let number = config.number;
                self.tpdos
                    .retain(|_, (n, k, _)| !(*n == node && *k == number));
                self.tpdos
                    .insert(config.cob_id, (node, number, config.mapping.entries));
            }
            Direction::Rx => {
                self.rpdos.insert((node, config.number), config);
            }
        }
        Ok(())
    }

    /// Sends RPDO `number` of `node` with one value per mapped object.
    pub fn send_rpdo(
        &mut self,
        node: NodeId,
        number: u8,
        values: &[&[u8]],
    ) -> Result<(), MasterError> {
        let config = self
            .rpdos
            .get(&(node, number))
            .ok_or_else(|| MasterError::Drive {
                node,
                message: format!("RPDO{number} is not configured"),
            })?;
        let cob = config.cob_id;
        let data = config
            .mapping
            .pack(values)
            .map_err(|source| MasterError::Pdo { node, cob, source })?;
        let f = CanFrame::new(CanId::Standard(cob), &data)?;
        self.send(&f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::memory::{MemoryBus, MemoryEndpoint};
    use crate::canopen::pdo::PdoMapping;
    use crate::canopen::sdo_server::{DictionaryStore, SdoServer};
    use crate::clock::SimClock;
    use std::sync::atomic::{AtomicBool, Ordering};

    const EDS: &str = include_str!("../../eds/harvester_cia402_drive.eds");

    fn node(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    fn od(n: NodeId) -> ObjectDictionary {
        crate::canopen::eds::parse("drive.eds", EDS, n).unwrap()
    }

    /// A drive that only serves SDOs, and on request sends one TPDO1 from its store, in a thread.
    struct Server {
        stop: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<DictionaryStore>>,
    }

    impl Server {
        fn start(mut ep: MemoryEndpoint, n: NodeId) -> Self {
            let stop = Arc::new(AtomicBool::new(false));
            let flag = stop.clone();
            let thread = std::thread::spawn(move || {
                let mut store = DictionaryStore::new(od(n));
                let mut server = SdoServer::new();
                while !flag.load(Ordering::SeqCst) {
                    let Ok(Some(CanEvent::Frame { frame, .. })) =
                        ep.receive(Duration::from_millis(5))
                    else {
                        continue;
                    };
                    if frame.id() == CanId::Standard(0x600 + u16::from(n.get()))
                        && let Some(answer) = server.handle(frame.data(), &mut store)
                    {
                        let f = CanFrame::new(CanId::Standard(0x580 + u16::from(n.get())), &answer)
                            .unwrap();
                        ep.send(&f).unwrap();
                    }
                    if frame.id() == CanId::Standard(0x080) {
                        // SYNC: TPDO1 as mapped by default (statusword, position actual).
                        let mut d = store.get(0x6041, 0).unwrap().to_vec();
                        d.extend_from_slice(store.get(0x6064, 0).unwrap());
                        let f =
                            CanFrame::new(CanId::Standard(0x180 + u16::from(n.get())), &d).unwrap();
                        ep.send(&f).unwrap();
                    }
                }
                store
            });
            Self {
                stop,
                thread: Some(thread),
            }
        }

        fn finish(mut self) -> DictionaryStore {
            self.stop.store(true, Ordering::SeqCst);
            self.thread.take().unwrap().join().unwrap()
        }
    }

    fn master(bus: &MemoryBus) -> Master<MemoryEndpoint> {
        let config = MasterConfig {
            sdo_timeout: Duration::from_millis(300),
            ..MasterConfig::default()
        };
        Master::new(bus.endpoint(), config, Arc::new(SimClock::new()))
    }

    #[test]
    fn expedited_and_segmented_transfers_both_ways() {
        let bus = MemoryBus::new();
        let n = node(3);
        let server = Server::start(bus.endpoint(), n);
        let mut m = master(&bus);
        assert_eq!(m.read::<u32>(n, 0x1000, 0).unwrap(), 0x0002_0192);
        assert_eq!(m.upload(n, 0x1008, 0).unwrap(), b"harvester CiA 402 drive");
        let label = b"joint 3, left shoulder: 21 bytes and more";
        m.download(n, 0x2000, 0, label).unwrap();
        assert_eq!(m.upload(n, 0x2000, 0).unwrap(), label);
        m.download(n, 0x2000, 0, b"").unwrap();
        assert_eq!(m.upload(n, 0x2000, 0).unwrap(), b"");
        m.download(n, 0x2000, 0, label).unwrap();
        m.write(n, 0x607A, 0, -123_456i32).unwrap();
        assert_eq!(m.read::<i32>(n, 0x607A, 0).unwrap(), -123_456);
        let id = m.identity(n).unwrap();
        assert_eq!(
            (id.vendor, id.product, id.serial),
            (0xEA1, 0x402, 0x1900_0003)
        );
        let store = server.finish();
        assert_eq!(store.get(0x2000, 0).unwrap(), label);
    }

    #[test]
    fn aborts_and_timeouts_name_the_node_and_the_object() {
        let bus = MemoryBus::new();
        let n = node(3);
        let server = Server::start(bus.endpoint(), n);
        let mut m = master(&bus);
        m.set_dictionary(n, od(n));
        let err = m.write(n, 0x6064, 0, 5i32).unwrap_err();
        assert_eq!(
            err.to_string(),
            "node 3, object 0x6064:00 (Position actual value): SDO abort 0x06010002 \
             (attempt to write a read only object)"
        );
        let err = m.upload(n, 0x5FFF, 0).unwrap_err();
        assert!(
            err.to_string()
                .contains("0x06020000 (object does not exist"),
            "{err}"
        );
        let err = m.write(n, 0x6040, 0, 1u32).unwrap_err();
        assert!(
            err.to_string()
                .contains("length of service parameter too high"),
            "{err}"
        );
        let err = m.read::<u16>(n, 0x1000, 0).unwrap_err();
        assert_eq!(
            err.to_string(),
            "node 3, object 0x1000:00 (Device type): 4 bytes where 2 were expected"
        );
        let err = m.read::<u32>(node(9), 0x1000, 0).unwrap_err();
        assert_eq!(
            err.to_string(),
            "node 9, object 0x1000:00: no SDO answer within 300ms"
        );
        server.finish();
    }

    #[test]
    fn tpdos_are_decoded_while_configuring_and_bad_mappings_refused() {
        let bus = MemoryBus::new();
        let n = node(2);
        let server = Server::start(bus.endpoint(), n);
        let mut m = master(&bus);
        m.set_dictionary(n, od(n));
        let tpdo = PdoConfig {
            direction: Direction::Tx,
            number: 1,
            cob_id: PdoConfig::default_cob(Direction::Tx, 1, n),
            transmission: 1,
            mapping: PdoMapping::new(vec![Mapped::new(0x6041, 0, 16), Mapped::new(0x6064, 0, 32)])
                .unwrap(),
        };
        m.configure_pdo(n, tpdo).unwrap();
        m.sync().unwrap();
        // The SYNC's TPDO arrives while the next SDO waits for its answer.
        m.read::<u32>(n, 0x1000, 0).unwrap();
        m.process_until(Instant::now() + Duration::from_millis(50))
            .unwrap();
        assert_eq!(m.tpdos_received(n), 1);
        assert_eq!(m.tpdo_value(n, 0x6064, 0), Some(&0i32.to_le_bytes()[..]));
        let bad = PdoConfig {
            direction: Direction::Tx,
            number: 2,
            cob_id: 0x282,
            transmission: 1,
            mapping: PdoMapping::new(vec![Mapped::new(0x1000, 0, 32)]).unwrap(),
        };
        let err = m.configure_pdo(n, bad).unwrap_err();
        assert_eq!(
            err.to_string(),
            "node 2, object 0x1000:00 (Device type): SDO abort 0x06040041 \
             (object cannot be mapped to the PDO)"
        );
        let store = server.finish();
        assert_eq!(store.get(0x1A00, 0).unwrap(), [2]);
        assert_eq!(store.get(0x1A00, 2).unwrap(), 0x6064_0020u32.to_le_bytes());
        assert_eq!(store.get(0x1800, 1).unwrap(), 0x182u32.to_le_bytes());
    }
}
