//! Process data objects (CiA 301 §7.2.2): what a mapping is (objects 0x1600.. for RPDOs, 0x1A00.. for
//! TPDOs: each sub-index `index << 16 | sub << 8 | bits`, §7.5.2.36), how a PDO's bytes are packed from
//! and unpacked into the mapped objects' values (little-endian, in mapping order, §7.2.2.3), and the
//! SDO writes that configure a mapping (the procedure of §7.5.2.36: invalidate the PDO, zero the
//! count, write the entries, write the count, validate).

use super::NodeId;
use super::od::ObjectDictionary;
use super::sdo::AbortCode;

/// Bit 31 of a PDO COB-ID: the PDO is not valid (§7.5.2.35, Table 71).
pub const COB_INVALID: u32 = 1 << 31;
/// Bit 30: no RTR allowed.
pub const COB_NO_RTR: u32 = 1 << 30;

/// Which way a PDO goes, seen from the drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// Received by the drive (the master's commands).
    Rx,
    /// Transmitted by the drive (its actual values).
    Tx,
}

/// One mapped object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mapped {
    pub index: u16,
    pub sub: u8,
    pub bits: u8,
}

impl Mapped {
    pub fn new(index: u16, sub: u8, bits: u8) -> Self {
        Self { index, sub, bits }
    }

    /// The mapping parameter's value.
    pub fn raw(&self) -> u32 {
        u32::from(self.index) << 16 | u32::from(self.sub) << 8 | u32::from(self.bits)
    }

    pub fn from_raw(raw: u32) -> Self {
        Self {
            index: (raw >> 16) as u16,
            sub: (raw >> 8) as u8,
            bits: raw as u8,
        }
    }
}

/// A PDO's mapping.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct PdoMapping {
    pub entries: Vec<Mapped>,
}

/// A PDO that does not fit its mapping.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PdoError {
    #[error("PDO of {got} bytes where the mapping gives {want}")]
    Length { got: usize, want: usize },
    #[error(
        "object 0x{index:04X}:{sub:02X} mapped with {bits} bits: only whole bytes are supported"
    )]
    NotBytes { index: u16, sub: u8, bits: u8 },
    #[error("mapping of {bits} bits exceeds the 64 bits of a PDO")]
    TooLong { bits: u32 },
    #[error("value of {got} bytes for object 0x{index:04X}:{sub:02X} mapped with {want}")]
    Value {
        index: u16,
        sub: u8,
        got: usize,
        want: usize,
    },
}

impl PdoMapping {
    pub fn new(entries: Vec<Mapped>) -> Result<Self, PdoError> {
        let m = Self { entries };
        m.check()?;
        Ok(m)
    }

    /// Byte-granular and at most 64 bits (a device with Granularity=8, CiA 306).
    pub fn check(&self) -> Result<(), PdoError> {
        let mut bits = 0u32;
        for e in &self.entries {
            if e.bits == 0 || e.bits % 8 != 0 {
                return Err(PdoError::NotBytes {
                    index: e.index,
                    sub: e.sub,
                    bits: e.bits,
                });
            }
            bits += u32::from(e.bits);
        }
        if bits > 64 {
            return Err(PdoError::TooLong { bits });
        }
        Ok(())
    }

    /// Bytes of the PDO.
    pub fn len(&self) -> usize {
        self.entries.iter().map(|e| usize::from(e.bits / 8)).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The PDO's data from one value per entry, each of its mapped length.
    pub fn pack(&self, values: &[&[u8]]) -> Result<Vec<u8>, PdoError> {
        if values.len() != self.entries.len() {
            return Err(PdoError::Length {
                got: values.len(),
                want: self.entries.len(),
            });
        }
        let mut out = Vec::with_capacity(self.len());
        for (e, v) in self.entries.iter().zip(values) {
            let want = usize::from(e.bits / 8);
            if v.len() != want {
                return Err(PdoError::Value {
                    index: e.index,
                    sub: e.sub,
                    got: v.len(),
                    want,
                });
            }
            out.extend_from_slice(v);
        }
        Ok(out)
    }

    /// Each entry's bytes of a received PDO; a PDO shorter or longer than the mapping is refused
    /// (CiA 301 §7.2.2.3 allows a longer one, but a drive that sends one is misconfigured).
    pub fn unpack<'a>(&self, data: &'a [u8]) -> Result<Vec<(Mapped, &'a [u8])>, PdoError> {
        if data.len() != self.len() {
            return Err(PdoError::Length {
                got: data.len(),
                want: self.len(),
            });
        }
        let mut at = 0;
        Ok(self
            .entries
            .iter()
            .map(|e| {
                let n = usize::from(e.bits / 8);
                let v = &data[at..at + n];
                at += n;
                (*e, v)
            })
            .collect())
    }

    /// Whether every entry may be mapped by the dictionary `od`; the abort a device gives
    /// otherwise (0x06040041).
    pub fn mappable(&self, od: &ObjectDictionary) -> Result<(), (Mapped, AbortCode)> {
        for e in &self.entries {
            match od.get(e.index, e.sub) {
                None => return Err((*e, AbortCode::NO_OBJECT)),
                Some(entry) if !entry.pdo_mappable => return Err((*e, AbortCode::NOT_MAPPABLE)),
                Some(entry) if entry.data_type.size() != Some(usize::from(e.bits / 8)) => {
                    return Err((*e, AbortCode::TYPE_LENGTH));
                }
                Some(_) => {}
            }
        }
        Ok(())
    }
}

/// What one PDO of one node is configured as.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PdoConfig {
    pub direction: Direction,
    /// 1-based PDO number: RPDO1 is 0x1400/0x1600, TPDO1 0x1800/0x1A00.
    pub number: u8,
    pub cob_id: u16,
    /// 1..=240: synchronous, every n-th SYNC; 254/255 event-driven (§7.5.2.35 Table 72).
    pub transmission: u8,
    pub mapping: PdoMapping,
}

impl PdoConfig {
    /// The default COB-ID of PDO `number` 1..=4 of `node` (the pre-defined connection set,
    /// CiA 301 §7.3.5 Table 39: TPDO1 0x180, RPDO1 0x200, TPDO2 0x280 ...).
    pub fn default_cob(direction: Direction, number: u8, node: NodeId) -> u16 {
        let base = match direction {
            Direction::Tx => 0x180,
            Direction::Rx => 0x200,
        };
        base + 0x100 * u16::from(number.saturating_sub(1)) + u16::from(node.get())
    }

    /// Communication and mapping parameter indices.
    pub fn indices(&self) -> (u16, u16) {
        let n = u16::from(self.number.saturating_sub(1));
        match self.direction {
            Direction::Rx => (0x1400 + n, 0x1600 + n),
            Direction::Tx => (0x1800 + n, 0x1A00 + n),
        }
    }

    /// The SDO downloads, in order, that configure this PDO (§7.5.2.36's procedure).
    pub fn writes(&self) -> Vec<(u16, u8, Vec<u8>)> {
        let (comm, map) = self.indices();
        let cob = u32::from(self.cob_id);
        let mut w = vec![
            (comm, 1, (cob | COB_INVALID).to_le_bytes().to_vec()),
            (comm, 2, vec![self.transmission]),
            (map, 0, vec![0]),
        ];
        for (i, e) in self.mapping.entries.iter().enumerate() {
            w.push((map, i as u8 + 1, e.raw().to_le_bytes().to_vec()));
        }
        w.push((map, 0, vec![self.mapping.entries.len() as u8]));
        w.push((comm, 1, cob.to_le_bytes().to_vec()));
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csp_rx() -> PdoMapping {
        PdoMapping::new(vec![Mapped::new(0x6040, 0, 16), Mapped::new(0x607A, 0, 32)]).unwrap()
    }

    #[test]
    fn pack_and_unpack_in_mapping_order() {
        let m = csp_rx();
        assert_eq!(Mapped::new(0x607A, 0, 32).raw(), 0x607A_0020);
        let data = m
            .pack(&[&0x000Fu16.to_le_bytes(), &(-1000i32).to_le_bytes()])
            .unwrap();
        assert_eq!(data, [0x0F, 0, 0x18, 0xFC, 0xFF, 0xFF]);
        let back = m.unpack(&data).unwrap();
        assert_eq!(back[1].1, (-1000i32).to_le_bytes());
        assert_eq!(
            m.unpack(&data[..5]).unwrap_err().to_string(),
            "PDO of 5 bytes where the mapping gives 6"
        );
    }

    #[test]
    fn bad_mappings_are_refused() {
        assert!(matches!(
            PdoMapping::new(vec![Mapped::new(0x6041, 0, 12)]),
            Err(PdoError::NotBytes { .. })
        ));
        assert!(matches!(
            PdoMapping::new(vec![Mapped::new(0x6064, 0, 32); 3]),
            Err(PdoError::TooLong { bits: 96 })
        ));
    }

    #[test]
    fn configuration_follows_the_procedure() {
        let node = NodeId::new(2).unwrap();
        let cfg = PdoConfig {
            direction: Direction::Rx,
            number: 1,
            cob_id: PdoConfig::default_cob(Direction::Rx, 1, node),
            transmission: 1,
            mapping: csp_rx(),
        };
        assert_eq!(cfg.cob_id, 0x202);
        let w = cfg.writes();
        assert_eq!(w[0], (0x1400, 1, 0x8000_0202u32.to_le_bytes().to_vec()));
        assert_eq!(w[2], (0x1600, 0, vec![0]));
        assert_eq!(w[3], (0x1600, 1, 0x6040_0010u32.to_le_bytes().to_vec()));
        assert_eq!(w[5], (0x1600, 0, vec![2]));
        assert_eq!(w[6], (0x1400, 1, 0x202u32.to_le_bytes().to_vec()));
        assert_eq!(PdoConfig::default_cob(Direction::Tx, 2, node), 0x282);
    }
}
