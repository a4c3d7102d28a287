//! The SDO server's side of CiA 301 §7.2.4.3: one transfer at a time, expedited and segmented, with
//! the abort codes of Table 22 for every refusal. It is the server of the emulated drives and of the
//! unit tests of the master's client; python `canopen`'s `LocalNode` is the independent server the
//! client is tested against. Pure: request bytes in, response bytes out, the values in an
//! [`ObjectStore`].

use super::master::MAX_SDO_BYTES;
use super::od::{ObjectAddress, ObjectDictionary};
use super::sdo::{AbortCode, Initiate, SdoRequest, SdoResponse, Segment};
use std::collections::BTreeMap;

/// Where the server reads and writes values.
pub trait ObjectStore {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, AbortCode>;
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode>;
}

/// The values of an object dictionary, starting at the defaults, with its access rights and sizes.
#[derive(Clone, Debug)]
pub struct DictionaryStore {
    pub od: ObjectDictionary,
    values: BTreeMap<ObjectAddress, Vec<u8>>,
}

impl DictionaryStore {
    pub fn new(od: ObjectDictionary) -> Self {
        let values = od
            .entries()
            .map(|e| {
                (
                    ObjectAddress {
                        index: e.index,
                        sub: e.sub,
                    },
                    e.default.clone(),
                )
            })
            .collect();
        Self { od, values }
    }

    /// The value, without access checks (the device's own view).
    pub fn get(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.values
            .get(&ObjectAddress { index, sub })
            .map(Vec::as_slice)
    }

    /// Sets a value without access checks (the device updating its own actual values).
    pub fn set(&mut self, index: u16, sub: u8, data: &[u8]) {
        if let Some(v) = self.values.get_mut(&ObjectAddress { index, sub }) {
            v.clear();
            v.extend_from_slice(data);
        }
    }

    fn check(&self, index: u16, sub: u8) -> Result<&super::od::Entry, AbortCode> {
        self.od.get(index, sub).ok_or(if self.od.has_object(index) {
            AbortCode::NO_SUB_INDEX
        } else {
            AbortCode::NO_OBJECT
        })
    }
}

impl ObjectStore for DictionaryStore {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, AbortCode> {
        if !self.check(index, sub)?.access.readable() {
            return Err(AbortCode::WRITE_ONLY);
        }
        Ok(self.get(index, sub).unwrap_or_default().to_vec())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        let entry = self.check(index, sub)?;
        if !entry.access.writable() {
            return Err(AbortCode::READ_ONLY);
        }
        if let Some(size) = entry.data_type.size() {
            if data.len() > size {
                return Err(AbortCode::TYPE_LENGTH_HIGH);
            }
            if data.len() < size {
                return Err(AbortCode::TYPE_LENGTH_LOW);
            }
        }
        self.set(index, sub, data);
        Ok(())
    }
}

#[derive(Clone, Debug, Default)]
enum Transfer {
    #[default]
    Idle,
    Download {
        index: u16,
        sub: u8,
        toggle: bool,
        size: Option<u32>,
        data: Vec<u8>,
    },
    Upload {
        index: u16,
        sub: u8,
        toggle: bool,
        data: Vec<u8>,
        at: usize,
    },
}

/// One SDO server channel.
#[derive(Clone, Debug, Default)]
pub struct SdoServer {
    transfer: Transfer,
}

fn abort(index: u16, sub: u8, code: AbortCode) -> SdoResponse {
    SdoResponse::Abort { index, sub, code }
}

impl SdoServer {
    pub fn new() -> Self {
        Self::default()
    }

    /// The answer to one request frame; `None` for an abort from the client (which is not
    /// answered, §7.2.4.3.17) and for a frame that is not 8 bytes long.
    pub fn handle(&mut self, request: &[u8], store: &mut impl ObjectStore) -> Option<[u8; 8]> {
        let req = match SdoRequest::decode(request) {
            Ok(r) => r,
            Err(super::sdo::SdoFrameError::Length(_)) => return None,
            Err(super::sdo::SdoFrameError::Specifier(_)) => {
                self.transfer = Transfer::Idle;
                return Some(abort(0, 0, AbortCode::COMMAND_SPECIFIER).encode());
            }
        };
        self.respond(req, store).map(|r| r.encode())
    }

    fn respond(&mut self, req: SdoRequest, store: &mut impl ObjectStore) -> Option<SdoResponse> {
        let transfer = std::mem::take(&mut self.transfer);
        Some(match (req, transfer) {
            (SdoRequest::Abort { .. }, _) => return None,
            (
                SdoRequest::InitiateDownload {
                    index,
                    sub,
                    initiate,
                },
                _,
            ) => match initiate {
                Initiate::Expedited { data, len } => {
                    match store.write(index, sub, &data[..usize::from(len)]) {
                        Ok(()) => SdoResponse::InitiateDownload { index, sub },
                        Err(code) => abort(index, sub, code),
                    }
                }
                Initiate::Segmented { size }
                    if size.is_some_and(|s| s as usize > MAX_SDO_BYTES) =>
                {
                    abort(index, sub, AbortCode::OUT_OF_MEMORY)
                }
                Initiate::Segmented { size } => {
                    self.transfer = Transfer::Download {
                        index,
                        sub,
                        toggle: false,
                        size,
                        data: Vec::new(),
                    };
                    SdoResponse::InitiateDownload { index, sub }
                }
            },
            (
                SdoRequest::DownloadSegment {
                    toggle,
                    last,
                    segment,
                },
                Transfer::Download {
                    index,
                    sub,
                    toggle: expected,
                    size,
                    mut data,
                },
            ) => {
                if toggle != expected {
                    return Some(abort(index, sub, AbortCode::TOGGLE_BIT));
                }
                data.extend_from_slice(segment.bytes());
                if data.len() > MAX_SDO_BYTES {
                    return Some(abort(index, sub, AbortCode::OUT_OF_MEMORY));
                }
                if !last {
                    self.transfer = Transfer::Download {
                        index,
                        sub,
                        toggle: !toggle,
                        size,
                        data,
                    };
                    return Some(SdoResponse::DownloadSegment { toggle });
                }
                if size.is_some_and(|s| s as usize != data.len()) {
                    return Some(abort(index, sub, AbortCode::TYPE_LENGTH));
                }
                match store.write(index, sub, &data) {
                    Ok(()) => SdoResponse::DownloadSegment { toggle },
                    Err(code) => abort(index, sub, code),
                }
            }
            (SdoRequest::InitiateUpload { index, sub }, _) => match store.read(index, sub) {
                Err(code) => abort(index, sub, code),
                // An empty value has no expedited form (see Initiate::for_data).
                Ok(data) if (1..=4).contains(&data.len()) => SdoResponse::InitiateUpload {
                    index,
                    sub,
                    initiate: Initiate::for_data(&data),
                },
                Ok(data) => {
                    let size = data.len() as u32;
                    self.transfer = Transfer::Upload {
                        index,
                        sub,
                        toggle: false,
                        data,
                        at: 0,
                    };
                    SdoResponse::InitiateUpload {
                        index,
                        sub,
                        initiate: Initiate::Segmented { size: Some(size) },
                    }
                }
            },
            (
                SdoRequest::UploadSegment { toggle },
                Transfer::Upload {
                    index,
                    sub,
                    toggle: expected,
                    data,
                    at,
                },
            ) => {
                if toggle != expected {
                    return Some(abort(index, sub, AbortCode::TOGGLE_BIT));
                }
                let end = (at + 7).min(data.len());
                let segment = Segment::new(&data[at..end]);
                let last = end == data.len();
                if !last {
                    self.transfer = Transfer::Upload {
                        index,
                        sub,
                        toggle: !toggle,
                        data,
                        at: end,
                    };
                }
                SdoResponse::UploadSegment {
                    toggle,
                    last,
                    segment,
                }
            }
            // A segment outside a transfer of its kind.
            (SdoRequest::DownloadSegment { .. } | SdoRequest::UploadSegment { .. }, _) => {
                abort(0, 0, AbortCode::COMMAND_SPECIFIER)
            }
        })
    }
}
