//! The messages between the shim (`preload.c`) and the server, one SOCK_SEQPACKET message each,
//! little-endian: a request is `kind: u32, word: u32` and a body; an answer is `errno: i32` (0 for
//! success) and a body, with a descriptor (SCM_RIGHTS) where one is handed over.
//!
//! | kind | word | request body | answer body, descriptor |
//! |---|---|---|---|
//! | 0 OPEN | open flags | the node's name (`video0`) | -, the node's descriptor |
//! | 1 IOCTL | the request number | the argument (`_IOC_SIZE` bytes), then the data it points to | the same, updated |
//! | 2 MMAP | 0 | offset: u64, length: u64 | -, the buffer's memfd |
//! | 3 EVENTS | 0 | - | the number of pending events: u32 |

use nix::errno::Errno;
use nix::sys::socket::{ControlMessage, MsgFlags, recv as sock_recv, sendmsg};
use std::io::IoSlice;
use std::os::fd::{AsRawFd, OwnedFd};

pub const MAX_MSG: usize = 65536;
pub const HEADER: usize = 8;

#[derive(Debug, PartialEq, Eq)]
pub enum Request<'a> {
    Open { flags: u32, name: &'a str },
    Ioctl { cmd: u32 },
    Mmap { offset: u64, len: u64 },
    Events,
}

pub fn parse(msg: &[u8]) -> Result<Request<'_>, String> {
    if msg.len() < HEADER {
        return Err(format!(
            "a message of {} bytes, shorter than its header",
            msg.len()
        ));
    }
    let word = |i: usize| u32::from_le_bytes([msg[i], msg[i + 1], msg[i + 2], msg[i + 3]]);
    match word(0) {
        0 => Ok(Request::Open {
            flags: word(4),
            name: std::str::from_utf8(&msg[HEADER..])
                .map_err(|_| "a node name that is not UTF-8")?,
        }),
        1 => Ok(Request::Ioctl { cmd: word(4) }),
        2 if msg.len() == HEADER + 16 => {
            let u64_at = |i: usize| u64::from_le_bytes(msg[i..i + 8].try_into().unwrap_or([0; 8]));
            Ok(Request::Mmap {
                offset: u64_at(HEADER),
                len: u64_at(HEADER + 8),
            })
        }
        3 => Ok(Request::Events),
        k => Err(format!("unknown message kind {k} ({} bytes)", msg.len())),
    }
}

pub fn recv(conn: &OwnedFd, buf: &mut [u8]) -> nix::Result<usize> {
    loop {
        match sock_recv(conn.as_raw_fd(), buf, MsgFlags::empty()) {
            Err(Errno::EINTR) => continue,
            r => return r,
        }
    }
}

/// Sends an answer: the result, the body and optionally a descriptor.
pub fn reply(
    conn: &OwnedFd,
    r: Result<(), Errno>,
    body: &[u8],
    fd: Option<&OwnedFd>,
) -> nix::Result<()> {
    let errno = match r {
        Ok(()) => 0i32,
        Err(e) => e as i32,
    };
    let head = errno.to_le_bytes();
    let iov = [IoSlice::new(&head), IoSlice::new(body)];
    let raw = fd.map(|f| [f.as_raw_fd()]);
    let cmsg: Vec<ControlMessage> = raw
        .as_ref()
        .map(|r| ControlMessage::ScmRights(r))
        .into_iter()
        .collect();
    sendmsg::<()>(conn.as_raw_fd(), &iov, &cmsg, MsgFlags::MSG_NOSIGNAL, None)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_and_bad_ones_are_named() {
        let mut open = vec![0, 0, 0, 0, 2, 8, 0, 0];
        open.extend_from_slice(b"video0");
        assert_eq!(
            parse(&open),
            Ok(Request::Open {
                flags: 0x802,
                name: "video0"
            })
        );
        let mut mmap = vec![2, 0, 0, 0, 0, 0, 0, 0];
        mmap.extend_from_slice(&4096u64.to_le_bytes());
        mmap.extend_from_slice(&100u64.to_le_bytes());
        assert_eq!(
            parse(&mmap),
            Ok(Request::Mmap {
                offset: 4096,
                len: 100
            })
        );
        assert!(parse(&[1, 0]).unwrap_err().contains("shorter"));
        assert!(
            parse(&[9, 0, 0, 0, 0, 0, 0, 0])
                .unwrap_err()
                .contains("kind 9")
        );
    }
}
