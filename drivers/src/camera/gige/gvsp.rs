//! GVSP packets: the GigE Vision stream protocol (GigE Vision 2.x, chapter 24 for the header, 25.x for
//! the image payload type's leader and trailer).
//!
//! A block (one frame) is a leader (packet id 0), payload packets 1..=n and a trailer (n + 1). The
//! standard header has a 16-bit block id and 24-bit packet id; with the EI flag (spec 24.2, "extended
//! ID") the block id is 64-bit and the packet id 32-bit. Every length is checked: a malformed packet is
//! an error, never a panic.

use super::gvcp::{be16, be32};
use super::{GigeError, Result};

/// IPv4 + UDP header bytes, counted in the stream channel packet size (spec 28.x SCPS).
pub const IP_UDP_OVERHEAD: usize = 28;
/// Standard GVSP header (spec 24.2.1).
pub const HEADER: usize = 8;
/// Extended-id GVSP header (spec 24.2.2).
pub const HEADER_EXTENDED: usize = 20;
/// Payload type of an image block (spec table 25-1).
pub const PAYLOAD_IMAGE: u16 = 0x0001;

/// What a packet carries (spec table 24-2, the packet format field).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Content {
    Leader,
    Trailer,
    Payload,
}

/// The image leader's fields (spec 25.2.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageLeader {
    pub payload_type: u16,
    pub timestamp: u64,
    pub pixel_format: u32,
    pub width: u32,
    pub height: u32,
    pub offset_x: u32,
    pub offset_y: u32,
}

/// One parsed packet; `data` borrows the datagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Packet<'a> {
    pub status: u16,
    pub block_id: u64,
    pub extended: bool,
    pub packet_id: u32,
    pub content: Content,
    /// Leader, trailer or payload bytes after the header.
    pub data: &'a [u8],
}

/// Parses one GVSP datagram.
pub fn parse(buf: &[u8]) -> Result<Packet<'_>> {
    if buf.len() < HEADER {
        return Err(GigeError::Malformed(format!(
            "GVSP packet of {} bytes",
            buf.len()
        )));
    }
    let info = be32(buf, 4);
    let extended = info & 0x8000_0000 != 0;
    let format = ((info >> 24) & 0x0F) as u8;
    let (block_id, packet_id, data) = if extended {
        if buf.len() < HEADER_EXTENDED {
            return Err(GigeError::Malformed(format!(
                "extended GVSP packet of {} bytes",
                buf.len()
            )));
        }
        let id = u64::from_be_bytes(buf[8..16].try_into().expect("8 bytes checked above"));
        (id, be32(buf, 16), &buf[HEADER_EXTENDED..])
    } else {
        (u64::from(be16(buf, 2)), info & 0x00FF_FFFF, &buf[HEADER..])
    };
    let content = match format {
        1 => Content::Leader,
        2 => Content::Trailer,
        3 => Content::Payload,
        f => {
            return Err(GigeError::Malformed(format!(
                "GVSP packet format {f} not supported"
            )));
        }
    };
    Ok(Packet {
        status: be16(buf, 0),
        block_id,
        extended,
        packet_id,
        content,
        data,
    })
}

/// Parses an image leader's data (spec 25.2.1: reserved, payload type, timestamp, format, geometry).
pub fn parse_image_leader(data: &[u8]) -> Result<ImageLeader> {
    if data.len() < 32 {
        return Err(GigeError::Malformed(format!(
            "image leader of {} bytes, needs 32",
            data.len()
        )));
    }
    let payload_type = be16(data, 2);
    if payload_type != PAYLOAD_IMAGE {
        return Err(GigeError::Malformed(format!(
            "payload type 0x{payload_type:04x} is not an image"
        )));
    }
    Ok(ImageLeader {
        payload_type,
        timestamp: (u64::from(be32(data, 4)) << 32) | u64::from(be32(data, 8)),
        pixel_format: be32(data, 12),
        width: be32(data, 16),
        height: be32(data, 20),
        offset_x: be32(data, 24),
        offset_y: be32(data, 28),
    })
}

/// Writes a packet header (the emulated camera's side) into `out`, which is cleared first.
pub fn write_header(
    out: &mut Vec<u8>,
    block_id: u64,
    extended: bool,
    packet_id: u32,
    content: Content,
) {
    out.clear();
    let format: u32 = match content {
        Content::Leader => 1,
        Content::Trailer => 2,
        Content::Payload => 3,
    };
    out.extend_from_slice(&0u16.to_be_bytes());
    if extended {
        out.extend_from_slice(&0u16.to_be_bytes());
        out.extend_from_slice(&(0x8000_0000 | (format << 24)).to_be_bytes());
        out.extend_from_slice(&block_id.to_be_bytes());
        out.extend_from_slice(&packet_id.to_be_bytes());
    } else {
        out.extend_from_slice(&(block_id as u16).to_be_bytes());
        out.extend_from_slice(&((format << 24) | (packet_id & 0x00FF_FFFF)).to_be_bytes());
    }
}

/// Appends an image leader's data (spec 25.2.1).
pub fn write_image_leader(out: &mut Vec<u8>, l: &ImageLeader) {
    out.extend_from_slice(&0u16.to_be_bytes());
    out.extend_from_slice(&PAYLOAD_IMAGE.to_be_bytes());
    out.extend_from_slice(&((l.timestamp >> 32) as u32).to_be_bytes());
    out.extend_from_slice(&(l.timestamp as u32).to_be_bytes());
    for v in [l.pixel_format, l.width, l.height, l.offset_x, l.offset_y] {
        out.extend_from_slice(&v.to_be_bytes());
    }
    out.extend_from_slice(&[0; 4]); // padding x, y
}

/// Appends an image trailer's data (spec 25.2.3: reserved, payload type, size y).
pub fn write_image_trailer(out: &mut Vec<u8>, height: u32) {
    out.extend_from_slice(&0u16.to_be_bytes());
    out.extend_from_slice(&PAYLOAD_IMAGE.to_be_bytes());
    out.extend_from_slice(&height.to_be_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_both_header_sizes() {
        for ext in [false, true] {
            let mut p = Vec::new();
            write_header(&mut p, 0x1_0000_0002, ext, 7, Content::Payload);
            p.extend_from_slice(&[1, 2, 3]);
            let got = parse(&p).unwrap();
            assert_eq!(got.block_id, if ext { 0x1_0000_0002 } else { 2 });
            assert_eq!(
                (got.packet_id, got.content, got.data),
                (7, Content::Payload, &[1u8, 2, 3][..])
            );
        }
    }

    #[test]
    fn leader_round_trip_and_malformed() {
        let l = ImageLeader {
            payload_type: PAYLOAD_IMAGE,
            timestamp: 1 << 40,
            pixel_format: 0x0108_0001,
            width: 640,
            height: 480,
            offset_x: 0,
            offset_y: 0,
        };
        let mut d = Vec::new();
        write_image_leader(&mut d, &l);
        assert_eq!(parse_image_leader(&d).unwrap(), l);
        assert!(parse_image_leader(&d[..20]).is_err());
        assert!(parse(&[0; 5]).is_err());
        assert!(parse(&[0, 0, 0, 1, 0x09, 0, 0, 0]).is_err());
        assert!(parse(&[0, 0, 0, 1, 0x81, 0, 0, 0, 0]).is_err());
    }
}
