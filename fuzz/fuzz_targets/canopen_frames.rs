//! The CANopen decoders the master and the emulated drives run on what the bus delivers: SDO requests
//! and responses, the SDO server's state machine over a dictionary, PDO unpacking against a mapping,
//! EMCY, NMT and SYNC, on arbitrary bytes.
//!
//! Properties: nothing panics; the SDO server answers every request with at most one frame, a
//! valid SDO response; PDO unpacking accepts exactly the mapped length.
#![no_main]

use drivers::canopen::emcy::Emergency;
use drivers::canopen::nmt::NmtCommand;
use drivers::canopen::pdo::{Mapped, PdoMapping};
use drivers::canopen::sdo::{SdoRequest, SdoResponse};
use drivers::canopen::sdo_server::{DictionaryStore, SdoServer};
use drivers::canopen::{NodeId, eds, sync};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

const EDS: &str = include_str!("../../drivers/eds/harvester_cia402_drive.eds");

fn store() -> DictionaryStore {
    static OD: OnceLock<DictionaryStore> = OnceLock::new();
    OD.get_or_init(|| {
        DictionaryStore::new(eds::parse("drive.eds", EDS, NodeId::new(1).unwrap()).unwrap())
    })
    .clone()
}

fuzz_target!(|data: &[u8]| {
    if let Ok(req) = SdoRequest::decode(data) {
        assert_eq!(SdoRequest::decode(&req.encode()), Ok(req));
    }
    if let Ok(resp) = SdoResponse::decode(data) {
        assert_eq!(SdoResponse::decode(&resp.encode()), Ok(resp));
    }
    let _ = Emergency::decode(data);
    let _ = NmtCommand::decode(data);
    let _ = sync::decode(data);
    // A mapping from the first bytes, a PDO from the rest.
    if let [n, rest @ ..] = data {
        let count = usize::from(*n % 4);
        if rest.len() >= 4 * count {
            let entries: Vec<Mapped> = rest[..4 * count]
                .chunks(4)
                .map(|c| Mapped::from_raw(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect();
            let mapping = PdoMapping { entries };
            if mapping.check().is_ok() {
                let pdo = &rest[4 * count..];
                match mapping.unpack(pdo) {
                    Ok(parts) => {
                        assert_eq!(pdo.len(), mapping.len());
                        assert_eq!(parts.len(), mapping.entries.len());
                    }
                    Err(_) => assert_ne!(pdo.len(), mapping.len()),
                }
            }
        }
    }
    // The server on a sequence of 8-byte requests.
    let mut server = SdoServer::new();
    let mut od = store();
    for req in data.chunks(8) {
        if let Some(answer) = server.handle(req, &mut od) {
            assert!(SdoResponse::decode(&answer).is_ok());
        }
    }
});
