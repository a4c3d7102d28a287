//! The object dictionary (CiA 301 §7.4): entries by index and sub-index, their data types (§7.1.6),
//! access and PDO mappability, and their values as the little-endian bytes that SDO and PDO carry.
//!
//! Values stay bytes here, as on the wire: the dictionary checks a written value's length against
//! the entry's type, and the typed views ([`DataType::decode`]) are for display and for the few
//! objects whose meaning the master knows (CiA 402's, the identity object).

use std::collections::BTreeMap;
use std::fmt;

/// The static data types of CiA 301 §7.1.6.3 (Table 44) this master handles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataType {
    Boolean,
    Integer8,
    Integer16,
    Integer32,
    Unsigned8,
    Unsigned16,
    Unsigned32,
    Real32,
    VisibleString,
    OctetString,
    Domain,
    Integer64,
    Unsigned64,
}

impl DataType {
    /// From the EDS `DataType` code (the object index of the type, CiA 301 Table 44).
    pub fn from_code(code: u16) -> Option<Self> {
        Some(match code {
            0x0001 => DataType::Boolean,
            0x0002 => DataType::Integer8,
            0x0003 => DataType::Integer16,
            0x0004 => DataType::Integer32,
            0x0005 => DataType::Unsigned8,
            0x0006 => DataType::Unsigned16,
            0x0007 => DataType::Unsigned32,
            0x0008 => DataType::Real32,
            0x0009 => DataType::VisibleString,
            0x000A => DataType::OctetString,
            0x000F => DataType::Domain,
            0x0015 => DataType::Integer64,
            0x001B => DataType::Unsigned64,
            _ => return None,
        })
    }

    /// Bytes of a fixed-size type; `None` for strings and domains.
    pub fn size(self) -> Option<usize> {
        Some(match self {
            DataType::Boolean | DataType::Integer8 | DataType::Unsigned8 => 1,
            DataType::Integer16 | DataType::Unsigned16 => 2,
            DataType::Integer32 | DataType::Unsigned32 | DataType::Real32 => 4,
            DataType::Integer64 | DataType::Unsigned64 => 8,
            DataType::VisibleString | DataType::OctetString | DataType::Domain => return None,
        })
    }

    pub fn is_signed(self) -> bool {
        matches!(
            self,
            DataType::Integer8 | DataType::Integer16 | DataType::Integer32 | DataType::Integer64
        )
    }

    /// A value's bytes shown as this type ("-12", "0x00020192", "\"drive\"").
    pub fn decode(self, bytes: &[u8]) -> String {
        match self.size() {
            Some(n) if bytes.len() == n => {
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(bytes);
                let raw = u64::from_le_bytes(b);
                if self == DataType::Real32 {
                    return f32::from_bits(raw as u32).to_string();
                }
                if self.is_signed() {
                    let shift = 64 - 8 * n as u32;
                    return (((raw << shift) as i64) >> shift).to_string();
                }
                format!("{raw:#0width$X}", width = 2 + 2 * n)
            }
            Some(n) => format!("{} bytes where {n} were expected", bytes.len()),
            None if self == DataType::VisibleString => {
                format!("{:?}", String::from_utf8_lossy(bytes))
            }
            None => bytes.iter().map(|b| format!("{b:02X}")).collect(),
        }
    }
}

/// Who may read and write an entry (EDS `AccessType`, CiA 306 §4.6.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    ReadOnly,
    WriteOnly,
    ReadWrite,
    Const,
}

impl Access {
    pub fn readable(self) -> bool {
        self != Access::WriteOnly
    }

    pub fn writable(self) -> bool {
        matches!(self, Access::WriteOnly | Access::ReadWrite)
    }
}

/// One sub-index of the dictionary.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub index: u16,
    pub sub: u8,
    /// `ParameterName`, with the parent's name for a sub-entry ("Identity object: Vendor-ID").
    pub name: String,
    pub data_type: DataType,
    pub access: Access,
    pub pdo_mappable: bool,
    /// The default value's bytes (with `$NODEID` resolved for the node the dictionary is for).
    pub default: Vec<u8>,
}

/// An object's index and sub-index, shown as CANopen tools do: `0x6064:00`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ObjectAddress {
    pub index: u16,
    pub sub: u8,
}

impl fmt::Display for ObjectAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}:{:02X}", self.index, self.sub)
    }
}

/// A device's object dictionary.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObjectDictionary {
    entries: BTreeMap<ObjectAddress, Entry>,
    /// Where it was read from, for messages.
    pub source: String,
}

impl ObjectDictionary {
    pub fn new(source: impl Into<String>) -> Self {
        Self {
            entries: BTreeMap::new(),
            source: source.into(),
        }
    }

    pub fn insert(&mut self, entry: Entry) {
        self.entries.insert(
            ObjectAddress {
                index: entry.index,
                sub: entry.sub,
            },
            entry,
        );
    }

    pub fn get(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.entries.get(&ObjectAddress { index, sub })
    }

    /// Whether any sub-index of `index` exists.
    pub fn has_object(&self, index: u16) -> bool {
        self.entries
            .range(ObjectAddress { index, sub: 0 }..=ObjectAddress { index, sub: 0xFF })
            .next()
            .is_some()
    }

    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.entries.values()
    }

    /// The entry's name for a message, or "unknown object" where the dictionary has none.
    pub fn describe(&self, index: u16, sub: u8) -> String {
        let addr = ObjectAddress { index, sub };
        match self.get(index, sub) {
            Some(e) => format!("{addr} ({})", e.name),
            None => format!("{addr}"),
        }
    }
}
