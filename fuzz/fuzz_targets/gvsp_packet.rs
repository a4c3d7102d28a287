//! GVSP packets and frame assembly: arbitrary datagrams mixed into the packets of three real frames.
//!
//! The input picks the packet size, the payload size and the id form (16-bit or extended 64-bit), then
//! a list of operations: send one packet of a real frame (any order, any number of times, or never),
//! send an arbitrary datagram, let time pass (resend requests, giving up). Properties: nothing panics;
//! every resend request is a range of packet ids of a block, in the block's id form; and every frame the assembler delivers is one of
//! the three, with exactly its pixels and geometry, and every one of its packets was sent at least
//! once; so a frame with holes, or pieced together from stray packets, is never delivered as good.
//! Arbitrary datagrams that parse as packets of the three frames' block ids are skipped: GVSP has no
//! checksum of its own (UDP's covers it), so such a packet is indistinguishable from a real one.
#![no_main]

use drivers::camera::gige::gvsp::{self, Content, ImageLeader};
use drivers::camera::gige::stream::{Assembler, Frame, RESEND_WAIT};
use libfuzzer_sys::fuzz_target;
use std::time::Instant;

struct Real {
    id: u64,
    extended: bool,
    leader: ImageLeader,
    pixels: Vec<u8>,
    data_size: usize,
}

impl Real {
    fn packets(&self) -> usize {
        self.pixels.len().div_ceil(self.data_size) + 2
    }

    fn packet(&self, pid: usize) -> Vec<u8> {
        let last = self.packets() - 1;
        let content = match pid {
            0 => Content::Leader,
            p if p == last => Content::Trailer,
            _ => Content::Payload,
        };
        let mut out = Vec::new();
        gvsp::write_header(&mut out, self.id, self.extended, pid as u32, content);
        match content {
            Content::Leader => gvsp::write_image_leader(&mut out, &self.leader),
            Content::Trailer => gvsp::write_image_trailer(&mut out, self.leader.height),
            Content::Payload => {
                let at = (pid - 1) * self.data_size;
                let end = (at + self.data_size).min(self.pixels.len());
                out.extend_from_slice(&self.pixels[at..end]);
            }
        }
        out
    }
}

fn check(f: &Frame, reals: &[Real], sent: &[Vec<bool>]) {
    let i = reals
        .iter()
        .position(|r| r.id == f.block_id)
        .expect("a frame with a block id nobody sent");
    let r = &reals[i];
    assert!(
        sent[i].iter().all(|&s| s),
        "frame {} delivered with holes",
        r.id
    );
    assert_eq!(
        f.data, r.pixels,
        "frame {} delivered with wrong pixels",
        r.id
    );
    assert_eq!(
        (f.width, f.height, f.pixel_format, f.timestamp),
        (
            r.leader.width,
            r.leader.height,
            r.leader.pixel_format,
            r.leader.timestamp
        )
    );
}

fuzz_target!(|data: &[u8]| {
    let [ds, ps, mode, ops @ ..] = data else {
        return;
    };
    let data_size = usize::from(*ds % 64) + 1;
    let payload = usize::from(*ps) * 4 + 1;
    let extended = mode & 1 != 0;
    let packet_size = data_size + gvsp::IP_UDP_OVERHEAD + gvsp::HEADER;
    let Ok(mut asm) = Assembler::new(packet_size, payload, mode & 2 != 0) else {
        return;
    };
    let base: u64 = if extended { (1 << 40) + 65_534 } else { 65_534 };
    let reals: Vec<Real> = (0..3u64)
        .map(|k| Real {
            // 16-bit ids wrap past 0xFFFF to 1 (0 is not a block id), across the three frames.
            id: if extended {
                base + k
            } else {
                (base + k - 1) % 0xFFFF + 1
            },
            extended,
            leader: ImageLeader {
                payload_type: gvsp::PAYLOAD_IMAGE,
                timestamp: 1000 + k,
                pixel_format: 0x0108_0001, // Mono8
                width: payload as u32,
                height: 1,
                offset_x: 0,
                offset_y: 0,
            },
            pixels: (0..payload)
                .map(|j| (j as u64 * 7 + k * 101) as u8)
                .collect(),
            data_size,
        })
        .collect();
    let mut sent: Vec<Vec<bool>> = reals.iter().map(|r| vec![false; r.packets()]).collect();
    let t0 = Instant::now();
    let mut t = t0;
    let mut requests = Vec::new();
    let mut delivered = 0u64;
    let mut rest = ops;
    while let [op, arg, tail @ ..] = rest {
        rest = tail;
        match op % 4 {
            0 | 1 => {
                let f = usize::from(*op / 4) % 3;
                let pid = usize::from(*arg) % reals[f].packets();
                sent[f][pid] = true;
                asm.push(&reals[f].packet(pid), t);
            }
            2 => {
                let n = usize::from(*arg).min(rest.len());
                let (datagram, tail) = rest.split_at(n);
                rest = tail;
                let forged =
                    gvsp::parse(datagram).is_ok_and(|p| reals.iter().any(|r| r.id == p.block_id));
                if !forged {
                    asm.push(datagram, t);
                }
            }
            _ => {
                t += RESEND_WAIT * u32::from(*arg % 4 + 1);
                asm.resend_requests(t, &mut requests);
                for r in &requests {
                    assert!(r.first <= r.last && (r.last as usize) < asm.packets());
                    if reals.iter().any(|x| x.id == r.block_id) {
                        assert_eq!(r.extended, extended, "resend in the wrong id form");
                    }
                }
            }
        }
        while let Some(f) = asm.take_complete() {
            check(&f, &reals, &sent);
            delivered += 1;
            asm.recycle(f);
        }
    }
    assert_eq!(asm.stats().frames, delivered);
});
