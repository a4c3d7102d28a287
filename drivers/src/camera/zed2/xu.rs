//! The ZED's UVC extension unit: the camera's vendor command channel, through which its serial
//! number is read.
//!
//! UVC 1.5 (USB Device Class Definition for Video Devices) section 4.2.2 lets an extension unit's
//! controls be read and written with the class requests of Table A-8 (SET_CUR, GET_CUR, GET_LEN,
//! GET_INFO ...); Linux's uvcvideo passes them through `UVCIOC_CTRL_QUERY` (linux/uvcvideo.h,
//! `struct uvc_xu_control_query`; the kernel's "Linux USB Video Class (UVC) driver" document).
//!
//! The ZED (its "CBS" firmware) has one such control: unit 4, selector 2, 384 bytes on USB 3
//! (GET_LEN says so). A command is written with SET_CUR and its answer read back with GET_CUR:
//! byte 0 is the task (0x50 set, 0x51 get), byte 1 the target (0xA1 the SPI flash, 0xA2 a system
//! register, 0xA3/0xA5 a sensor register over I2C), bytes 5-8 the address (big-endian), bytes
//! 11-12 the length; the answer's data starts at byte 17. The unit's unique id sits in the flash
//! at 0x18000: "OV" and the serial number as 8 BCD digits (what Stereolabs' `zed-open-capture`
//! reads, prints with `%x` and reads back as decimal).

use std::fmt;

/// `UVCIOC_CTRL_QUERY`: `_IOWR('u', 0x21, struct uvc_xu_control_query)` (16 bytes on 64-bit).
pub const UVCIOC_CTRL_QUERY: u32 = 0xC010_7521;

/// `struct uvc_xu_control_query` (linux/uvcvideo.h).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct UvcXuControlQuery {
    pub unit: u8,
    pub selector: u8,
    /// A UVC request code ([`request`]).
    pub query: u8,
    pub size: u16,
    pub data: *mut u8,
}

/// UVC 1.5 Table A-8, the request codes.
pub mod request {
    pub const SET_CUR: u8 = 0x01;
    pub const GET_CUR: u8 = 0x81;
    pub const GET_MIN: u8 = 0x82;
    pub const GET_MAX: u8 = 0x83;
    pub const GET_RES: u8 = 0x84;
    pub const GET_LEN: u8 = 0x85;
    pub const GET_INFO: u8 = 0x86;
    pub const GET_DEF: u8 = 0x87;
}

/// The vendor command channel's unit, selector and length (USB 3).
pub const CBS_UNIT: u8 = 4;
pub const CBS_SELECTOR: u8 = 2;
pub const CBS_LEN: usize = 384;
/// Command bytes 0 and 1.
pub const TASK_GET: u8 = 0x51;
pub const TARGET_FLASH: u8 = 0xA1;
/// Where the answer's data starts.
pub const ANSWER_DATA: usize = 17;
/// The unique id's address in the SPI flash and its length (`O`, `V`, 4 BCD bytes).
pub const UNIQUE_ID_ADDR: u32 = 0x18000;
pub const UNIQUE_ID_LEN: u16 = 6;

/// The SET_CUR payload that reads `len` bytes of the SPI flash at `addr`.
pub fn flash_read_command(addr: u32, len: u16) -> [u8; CBS_LEN] {
    let mut c = [0u8; CBS_LEN];
    c[0] = TASK_GET;
    c[1] = TARGET_FLASH;
    c[2] = 0x03; // the SPI flash's READ opcode
    c[5..9].copy_from_slice(&addr.to_be_bytes());
    // Bytes 9-10: a transfer flag (0x9000) plus the length, as the firmware expects.
    c[9..11].copy_from_slice(&(0x9000u16 | len).to_be_bytes());
    c[11..13].copy_from_slice(&len.to_be_bytes());
    c
}

/// A malformed answer of the extension unit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct XuError(pub String);

impl fmt::Display for XuError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ZED extension unit: {}", self.0)
    }
}

impl std::error::Error for XuError {}

/// The GET_LEN answer (2 bytes, little-endian, UVC 1.5 4.1.2).
pub fn parse_len(answer: &[u8]) -> Result<usize, XuError> {
    match answer {
        [lo, hi] => Ok(u16::from_le_bytes([*lo, *hi]) as usize),
        _ => Err(XuError(format!(
            "GET_LEN answered {} bytes, not 2",
            answer.len()
        ))),
    }
}

/// The data of a flash read's GET_CUR `answer` to `command` ([`flash_read_command`]).
pub fn flash_data<'a>(command: &[u8], answer: &'a [u8]) -> Result<&'a [u8], XuError> {
    if answer.len() != CBS_LEN || command.len() != CBS_LEN {
        return Err(XuError(format!(
            "an answer of {} bytes to a command of {}, not {CBS_LEN}",
            answer.len(),
            command.len()
        )));
    }
    if answer[..2] != command[..2] || answer[5..9] != command[5..9] {
        return Err(XuError(format!(
            "the answer is to another command (task {:#04x} target {:#04x} address {:02x?}, asked {:#04x} {:#04x} {:02x?})",
            answer[0],
            answer[1],
            &answer[5..9],
            command[0],
            command[1],
            &command[5..9]
        )));
    }
    let len = u16::from_be_bytes([command[11], command[12]]) as usize;
    answer.get(ANSWER_DATA..ANSWER_DATA + len).ok_or_else(|| {
        XuError(format!(
            "a flash read of {len} bytes does not fit the answer"
        ))
    })
}

/// The serial number in the unit's unique id (`O`, `V`, then 8 BCD digits).
pub fn parse_serial(unique_id: &[u8]) -> Result<u32, XuError> {
    let [b'O', b'V', d @ ..] = unique_id else {
        return Err(XuError(format!(
            "the unique id does not start with \"OV\": {unique_id:02x?}"
        )));
    };
    let [a, b, c, e] = d else {
        return Err(XuError(format!(
            "the unique id has {} bytes, not 6",
            unique_id.len()
        )));
    };
    let mut serial = 0u32;
    for byte in [a, b, c, e] {
        for nibble in [byte >> 4, byte & 0x0F] {
            if nibble > 9 {
                return Err(XuError(format!(
                    "the serial number {:02x?} is not BCD",
                    [a, b, c, e]
                )));
            }
            serial = serial * 10 + u32::from(nibble);
        }
    }
    Ok(serial)
}

/// The unique id of `serial` (at most 8 digits): the emulated camera's flash.
pub fn unique_id(serial: u32) -> Result<[u8; 6], XuError> {
    if serial > 99_999_999 {
        return Err(XuError(format!("serial {serial} has more than 8 digits")));
    }
    let mut id = [b'O', b'V', 0, 0, 0, 0];
    let digits = format!("{serial:08}");
    for (i, pair) in digits.as_bytes().chunks(2).enumerate() {
        id[2 + i] = ((pair[0] - b'0') << 4) | (pair[1] - b'0');
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serials_round_trip_through_the_unique_id() {
        for s in [0, 1267, 8452341, 99_999_999] {
            assert_eq!(parse_serial(&unique_id(s).unwrap()), Ok(s));
        }
        assert_eq!(
            unique_id(8452341).unwrap(),
            [b'O', b'V', 0x08, 0x45, 0x23, 0x41]
        );
        assert!(unique_id(100_000_000).is_err());
        assert!(
            parse_serial(b"XV\x08\x45\x23\x41")
                .unwrap_err()
                .0
                .contains("OV")
        );
        assert!(
            parse_serial(b"OV\x08\x4a\x23\x41")
                .unwrap_err()
                .0
                .contains("BCD")
        );
        assert!(parse_serial(b"OV\x08").unwrap_err().0.contains("not 6"));
    }

    #[test]
    fn flash_answers_are_checked_against_their_command() {
        let cmd = flash_read_command(UNIQUE_ID_ADDR, UNIQUE_ID_LEN);
        let mut answer = cmd;
        answer[ANSWER_DATA..ANSWER_DATA + 6].copy_from_slice(b"OV\x01\x02\x03\x04");
        assert_eq!(flash_data(&cmd, &answer).unwrap(), b"OV\x01\x02\x03\x04");
        let other = flash_read_command(0x1000, 6);
        assert!(
            flash_data(&other, &answer)
                .unwrap_err()
                .0
                .contains("another command")
        );
        assert!(
            flash_data(&cmd, &answer[..100])
                .unwrap_err()
                .0
                .contains("100 bytes")
        );
        assert_eq!(parse_len(&[0x80, 0x01]), Ok(384));
        assert!(parse_len(&[1]).is_err());
    }
}
