//! The frame decoder on arbitrary bytes, delivered in arbitrary pieces.
//!
//! Properties: it never panics; its memory stays bounded; every frame it yields is really in the input
//! (re-encoded, its exact bytes occur there, CRC and all), so garbage, truncated frames and oversize
//! lengths never yield a command of their own; and message decoding of every yielded frame returns a
//! value or a typed error, never a panic.
#![no_main]

use drivers::arm::protocol::{CtrlMsg, Decoder, HostMsg, MAX_FRAME};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The first byte picks the piece size, so that the same stream is also fed in fragments.
    let Some((&split, stream)) = data.split_first() else {
        return;
    };
    let piece = usize::from(split).max(1);
    let mut decoder = Decoder::new();
    for chunk in stream.chunks(piece) {
        decoder.push(chunk);
        while let Some(decoded) = decoder.next_frame() {
            let Ok(frame) = decoded else { continue };
            let bytes = frame.encode().expect("a decoded frame re-encodes");
            assert!(
                stream.windows(bytes.len()).any(|w| w == bytes),
                "decoder yielded a frame that is not in its input"
            );
            let _ = HostMsg::from_frame(&frame);
            let _ = CtrlMsg::from_frame(&frame);
        }
        assert!(
            decoder.buffered() <= MAX_FRAME,
            "decoder holds {} bytes",
            decoder.buffered()
        );
    }
});
