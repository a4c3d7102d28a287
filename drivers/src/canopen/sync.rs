//! The SYNC object (CiA 301 §7.2.5): COB-ID 0x080 by default (object 0x1005), no data, or one byte of
//! counter 1..=240 when the synchronous counter overflow value (0x1019) is set.

use crate::can::{CanFrame, CanId};

/// Default COB-ID of SYNC.
pub const SYNC_COB: u16 = 0x080;

/// The SYNC frame with an optional counter.
pub fn frame(counter: Option<u8>) -> CanFrame {
    let data: &[u8] = match &counter {
        Some(c) => std::slice::from_ref(c),
        None => &[],
    };
    CanFrame::new(CanId::Standard(SYNC_COB), data).expect("at most one byte")
}

/// The counter of a SYNC frame; `None` for the plain SYNC, an error for any other length or a counter
/// outside 1..=240.
pub fn decode(data: &[u8]) -> Result<Option<u8>, String> {
    match data {
        [] => Ok(None),
        [c @ 1..=240] => Ok(Some(*c)),
        [c] => Err(format!("SYNC counter {c} outside 1..=240")),
        _ => Err(format!("SYNC of {} bytes: 0 or 1 expected", data.len())),
    }
}

/// Counts SYNCs with the counter wrapping at the overflow value, §7.2.5.2.
#[derive(Clone, Copy, Debug)]
pub struct SyncCounter {
    overflow: Option<u8>,
    next: u8,
}

impl SyncCounter {
    /// `overflow` 2..=240 sends a counter; `None` sends plain SYNCs.
    pub fn new(overflow: Option<u8>) -> Self {
        Self { overflow, next: 1 }
    }

    /// The next SYNC frame.
    pub fn next_frame(&mut self) -> CanFrame {
        let counter = self.overflow.map(|max| {
            let c = self.next;
            self.next = if c >= max { 1 } else { c + 1 };
            c
        });
        frame(counter)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_wraps_at_the_overflow_value() {
        let mut c = SyncCounter::new(Some(3));
        let got: Vec<Vec<u8>> = (0..5).map(|_| c.next_frame().data().to_vec()).collect();
        assert_eq!(got, vec![vec![1], vec![2], vec![3], vec![1], vec![2]]);
        assert!(SyncCounter::new(None).next_frame().data().is_empty());
        assert_eq!(decode(&[7]), Ok(Some(7)));
        assert!(decode(&[241]).is_err());
        assert!(decode(&[1, 2]).is_err());
    }
}
