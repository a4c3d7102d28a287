//! The emulated camera's side of the ZED's vendor extension unit (unit 4, selector 2; the command
//! layout is in [`drivers::camera::zed2::xu`]): GET_LEN and GET_INFO answer as uvcvideo passes
//! them on, SET_CUR takes a command and GET_CUR returns its answer. A flash read of the unique id
//! answers "OV" and the serial number; register reads and writes are kept (a write is read back),
//! as the firmware does; every other address of the flash reads as erased (0xFF).
//!
//! uvcvideo's errors for UVCIOC_CTRL_QUERY (the kernel's UVC driver document): ENOENT for a unit or
//! selector that does not exist, ENOBUFS for a size other than the control's, EBADRQC for a
//! request the control does not support.

use drivers::camera::zed2::xu::{
    ANSWER_DATA, CBS_LEN, CBS_SELECTOR, CBS_UNIT, TARGET_FLASH, UNIQUE_ID_ADDR, request,
};
use nix::errno::Errno;
use std::collections::HashMap;

pub struct VendorUnit {
    unique_id: [u8; 6],
    registers: HashMap<(u8, u32), u8>,
    answer: Vec<u8>,
}

impl VendorUnit {
    pub fn new(unique_id: [u8; 6]) -> Self {
        Self {
            unique_id,
            registers: HashMap::new(),
            answer: vec![0; CBS_LEN],
        }
    }

    /// One UVCIOC_CTRL_QUERY: `data` is the query's buffer (read for SET_CUR, written otherwise).
    pub fn query(
        &mut self,
        unit: u8,
        selector: u8,
        query: u8,
        data: &mut [u8],
    ) -> Result<(), Errno> {
        if unit != CBS_UNIT || selector != CBS_SELECTOR {
            return Err(Errno::ENOENT);
        }
        let need = match query {
            request::GET_LEN => 2,
            request::GET_INFO => 1,
            request::SET_CUR
            | request::GET_CUR
            | request::GET_DEF
            | request::GET_MIN
            | request::GET_MAX
            | request::GET_RES => CBS_LEN,
            _ => return Err(Errno::EBADRQC),
        };
        if data.len() != need {
            return Err(Errno::ENOBUFS);
        }
        match query {
            request::GET_LEN => data.copy_from_slice(&(CBS_LEN as u16).to_le_bytes()),
            // Supports GET and SET (UVC 1.5 4.1.2, GET_INFO bitmap D0, D1).
            request::GET_INFO => data[0] = 0x03,
            request::SET_CUR => self.command(data),
            request::GET_CUR => data.copy_from_slice(&self.answer),
            _ => data.fill(0),
        }
        Ok(())
    }

    fn command(&mut self, cmd: &[u8]) {
        let mut answer = cmd.to_vec();
        let addr = u32::from_be_bytes([cmd[5], cmd[6], cmd[7], cmd[8]]);
        let (task, target) = (cmd[0], cmd[1]);
        if target == TARGET_FLASH {
            let len = (u16::from_be_bytes([cmd[11], cmd[12]]) as usize).min(CBS_LEN - ANSWER_DATA);
            for (i, out) in answer[ANSWER_DATA..ANSWER_DATA + len]
                .iter_mut()
                .enumerate()
            {
                let a = addr.wrapping_add(i as u32);
                *out = a
                    .checked_sub(UNIQUE_ID_ADDR)
                    .and_then(|k| self.unique_id.get(k as usize))
                    .copied()
                    .unwrap_or(0xFF);
            }
        } else if task == 0x50 {
            self.registers.insert((target, addr), cmd[16]);
        } else {
            answer[ANSWER_DATA] = self.registers.get(&(target, addr)).copied().unwrap_or(0);
        }
        self.answer = answer;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drivers::camera::zed2::xu::{
        UNIQUE_ID_LEN, flash_data, flash_read_command, parse_serial, unique_id,
    };

    #[test]
    fn the_serial_reads_back_through_set_and_get() {
        let mut u = VendorUnit::new(unique_id(8452341).unwrap());
        let mut len = [0u8; 2];
        u.query(4, 2, request::GET_LEN, &mut len).unwrap();
        assert_eq!(u16::from_le_bytes(len), 384);
        let mut cmd = flash_read_command(UNIQUE_ID_ADDR, UNIQUE_ID_LEN);
        u.query(4, 2, request::SET_CUR, &mut cmd).unwrap();
        let mut answer = [0u8; CBS_LEN];
        u.query(4, 2, request::GET_CUR, &mut answer).unwrap();
        let id = flash_data(&cmd, &answer).unwrap();
        assert_eq!(parse_serial(id), Ok(8452341));
        assert_eq!(
            u.query(3, 2, request::GET_CUR, &mut answer),
            Err(Errno::ENOENT)
        );
        assert_eq!(
            u.query(4, 2, request::GET_CUR, &mut answer[..64]),
            Err(Errno::ENOBUFS)
        );
        assert_eq!(u.query(4, 2, 0x42, &mut answer), Err(Errno::EBADRQC));
    }
}
