//! The ZED's extension-unit answers as `drivers::camera::zed2::xu` reads them, on arbitrary bytes.
//!
//! Properties: parsing never panics; a flash answer is accepted only when it is exactly the
//! control's 384 bytes and echoes the command's task, target and address, and its data is exactly
//! the length the command asked for; GET_LEN is accepted only at 2 bytes; a serial is accepted only
//! from "OV" and four BCD bytes, and writing it back gives those same bytes.
#![no_main]

use drivers::camera::zed2::xu;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The first four bytes pick the command (address and length); the rest is the answer.
    let [a, b, c, d, answer @ ..] = data else {
        return;
    };
    let addr = u32::from_be_bytes([0, *a, *b, *c]);
    let len = u16::from(*d) * 2;
    let command = xu::flash_read_command(addr, len);
    if let Ok(payload) = xu::flash_data(&command, answer) {
        assert_eq!(answer.len(), xu::CBS_LEN);
        assert_eq!(payload.len(), usize::from(len));
        assert_eq!(&answer[..2], &command[..2], "accepted another task's answer");
        assert_eq!(&answer[5..9], &command[5..9], "accepted another address's answer");
        assert_eq!(payload, &answer[xu::ANSWER_DATA..xu::ANSWER_DATA + usize::from(len)]);
    }
    if let Ok(n) = xu::parse_len(answer) {
        assert_eq!(answer.len(), 2);
        assert_eq!(n, usize::from(u16::from_le_bytes([answer[0], answer[1]])));
    }
    if let Ok(serial) = xu::parse_serial(answer) {
        assert!(serial <= 99_999_999);
        assert_eq!(&xu::unique_id(serial).expect("8 digits")[..], answer, "serial does not round-trip");
    }
});
