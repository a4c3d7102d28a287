//! GVCP acknowledges as our control channel and discovery read them, on arbitrary datagrams.
//!
//! Properties: parsing never panics and never trusts a length past the datagram; an ack is accepted
//! as the answer of a request only when it carries that request's id, SUCCESS and the expected answer
//! code; register and memory payloads are accepted only at exactly the size asked for; the device-side
//! parsers (commands, PACKETRESEND) return a value or an error.
#![no_main]

use drivers::camera::gige::DeviceInfo;
use drivers::camera::gige::gvcp::{self, AckOutcome, code};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The first two bytes pick the request id and how many registers / bytes were asked for.
    let [a, b, raw @ ..] = data else {
        return;
    };
    let id = u16::from_be_bytes([*a, *b]);
    if let Ok(ack) = gvcp::parse_ack(raw) {
        let len = usize::from(u16::from_be_bytes([raw[4], raw[5]]));
        assert_eq!(
            ack.payload.len(),
            len,
            "payload is not the announced length"
        );
        assert!(8 + len <= raw.len());
        let regs = usize::from(*a % 8);
        if let Ok(v) = gvcp::readreg_values(ack.payload, regs) {
            assert_eq!(v.len(), regs);
        }
        let count = usize::from(*b) * 4;
        let addr = u32::from_be_bytes([0, 0, *a, *b]);
        if let Ok(d) = gvcp::readmem_data(ack.payload, addr, count) {
            assert_eq!(d.len(), count);
            assert_eq!(&ack.payload[..4], &addr.to_be_bytes());
        }
        let from = std::net::SocketAddr::from(([127, 0, 0, 1], 3956));
        let _ = DeviceInfo::parse(from, ack.payload);
    }
    for (name, answer) in [
        ("READREG", code::READREG_ACK),
        ("WRITEREG", code::WRITEREG_ACK),
        ("READMEM", code::READMEM_ACK),
        ("WRITEMEM", code::WRITEMEM_ACK),
    ] {
        match gvcp::interpret_ack(raw, id, name, answer) {
            AckOutcome::Done(Ok(_)) => {
                assert_eq!(
                    &raw[0..2],
                    &[0, 0],
                    "accepted an ack whose status is not SUCCESS"
                );
                assert_eq!(
                    &raw[2..4],
                    &answer.to_be_bytes(),
                    "accepted the wrong answer"
                );
                assert_eq!(
                    &raw[6..8],
                    &id.to_be_bytes(),
                    "accepted another request's ack"
                );
            }
            AckOutcome::Done(Err(_)) | AckOutcome::Pending(_) => {
                assert_eq!(
                    &raw[6..8],
                    &id.to_be_bytes(),
                    "another request's ack answered"
                );
            }
            AckOutcome::Ignore => {}
        }
    }
    if let Ok(cmd) = gvcp::parse_cmd(raw) {
        assert!(8 + cmd.payload.len() <= raw.len());
        let _ = gvcp::parse_resend(cmd.flags, cmd.payload);
    }
});
