//! The slcan line decoder and both ends' parsers on arbitrary bytes, in arbitrary pieces.
//!
//! Properties: nothing panics; the decoder holds at most one line plus what was pushed and not yet
//! split; every line is at most `MAX_LINE` bytes; a command or reply that parses re-encodes to exactly
//! its line, and a reply re-parses from its encoding (so nothing outside the Lawicel syntax is
//! taken for a frame or a command).
#![no_main]

use drivers::can::slcan::{Command, Decoder, Line, MAX_LINE, Reply};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&split, stream)) = data.split_first() else {
        return;
    };
    let piece = usize::from(split).max(1);
    let mut decoder = Decoder::new();
    for chunk in stream.chunks(piece) {
        decoder.push(chunk);
        while let Some(line) = decoder.next_line() {
            let Ok(line) = line else { continue };
            assert!(line.body.len() <= MAX_LINE);
            if let Ok(Some(cmd)) = Command::parse(&line) {
                let mut bytes = line.body.clone();
                bytes.push(b'\r');
                // Hex digits may come in lower case; the encoder writes upper case.
                assert_eq!(cmd.encode(), bytes.to_ascii_uppercase_hex());
            }
            if let Ok(reply) = Reply::parse(&line) {
                let bytes = reply.encode();
                let again = Line {
                    body: bytes[..bytes.len() - 1].to_vec(),
                    bell: bytes.last() == Some(&0x07),
                };
                assert_eq!(Reply::parse(&again), Ok(reply));
            }
        }
        assert!(decoder.buffered() <= MAX_LINE + chunk.len());
    }
});

trait UpperHex {
    fn to_ascii_uppercase_hex(&self) -> Vec<u8>;
}

impl UpperHex for Vec<u8> {
    /// The line with its hex digits upper-cased; the command letter (t/T/r/R, s, ...) kept.
    fn to_ascii_uppercase_hex(&self) -> Vec<u8> {
        let mut v = self.clone();
        for b in v.iter_mut().skip(1) {
            b.make_ascii_uppercase();
        }
        v
    }
}
