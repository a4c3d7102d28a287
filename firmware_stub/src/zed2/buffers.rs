//! The emulated node's capture buffers: each a memfd the server maps to fill and passes to the
//! application's mmap() (V4L2 UAPI, "Streaming I/O (Memory Mapping)"), with the queue states of
//! VIDIOC_QBUF / VIDIOC_DQBUF.

use nix::sys::socket::{MsgFlags, send};
use std::collections::VecDeque;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::Arc;

/// One buffer's memory, shared with the application through its memfd.
pub struct Memory {
    pub fd: OwnedFd,
    ptr: *mut u8,
    pub len: usize,
}

// SAFETY: the mapping is owned by this value and only written under the device's lock.
unsafe impl Send for Memory {}

impl Memory {
    pub fn new(len: usize) -> std::io::Result<Self> {
        // SAFETY: plain system calls on a name we own; the results are checked.
        unsafe {
            let fd = libc::memfd_create(c"zed2-buffer".as_ptr(), libc::MFD_CLOEXEC);
            if fd < 0 {
                return Err(std::io::Error::last_os_error());
            }
            let fd = OwnedFd::from_raw_fd(fd);
            if libc::ftruncate(fd.as_raw_fd(), len as libc::off_t) < 0 {
                return Err(std::io::Error::last_os_error());
            }
            let ptr = libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd.as_raw_fd(),
                0,
            );
            if ptr == libc::MAP_FAILED {
                return Err(std::io::Error::last_os_error());
            }
            Ok(Self {
                fd,
                ptr: ptr.cast(),
                len,
            })
        }
    }

    pub fn bytes(&mut self) -> &mut [u8] {
        // SAFETY: `ptr` maps `len` bytes for as long as `self` lives.
        unsafe { std::slice::from_raw_parts_mut(self.ptr, self.len) }
    }
}

impl Drop for Memory {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `new`.
        unsafe { libc::munmap(self.ptr.cast(), self.len) };
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    Dequeued,
    Queued,
    Done,
}

pub struct Buffer {
    pub memory: Memory,
    pub state: State,
    pub bytesused: u32,
    pub sequence: u32,
    pub timestamp: libc::timeval,
}

/// The buffers of the file handle that allocated them (the queue's owner).
pub struct Queue {
    pub owner: u64,
    pub buffers: Vec<Buffer>,
    /// The image size each buffer holds, and the page-aligned stride of their mmap offsets.
    pub size: usize,
    pub stride: usize,
    pub queued: VecDeque<usize>,
    pub done: VecDeque<usize>,
    pub streaming: bool,
    /// Frames the sensor has produced since STREAMON, delivered or not.
    pub sequence: u32,
    /// The device's count of STREAMONs at this queue's last one (unique over queues), so that an
    /// old stream thread stops.
    pub generation: u64,
    /// The owner's end of its node descriptor: one message per filled buffer.
    pub events: Arc<OwnedFd>,
}

impl Queue {
    /// Returns every buffer to the application (STREAMOFF, V4L2 UAPI VIDIOC_STREAMON).
    pub fn stop(&mut self) {
        self.streaming = false;
        self.queued.clear();
        self.done.clear();
        for b in &mut self.buffers {
            b.state = State::Dequeued;
        }
    }

    /// Fills the next queued buffer with `frame` (the sensor's `sequence`-th), or returns false when
    /// the application has queued none (the frame is lost, which the sequence gap shows).
    /// `mark` edits the copy in the buffer (the sequence stamp), so that the frame is copied once.
    pub fn deliver(
        &mut self,
        frame: &[u8],
        sequence: u32,
        timestamp: libc::timeval,
        mark: impl FnOnce(&mut [u8]),
    ) -> bool {
        let Some(i) = self.queued.pop_front() else {
            return false;
        };
        let b = &mut self.buffers[i];
        let n = frame.len().min(b.memory.len);
        b.memory.bytes()[..n].copy_from_slice(&frame[..n]);
        mark(&mut b.memory.bytes()[..n]);
        b.bytesused = n as u32;
        b.sequence = sequence;
        b.timestamp = timestamp;
        b.state = State::Done;
        self.done.push_back(i);
        // The application may have closed its end; then nobody waits for this.
        let _ = send(self.events.as_raw_fd(), &[1], MsgFlags::MSG_DONTWAIT);
        true
    }
}

/// CLOCK_MONOTONIC seconds as a timeval: the V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC clock.
pub fn timeval_of(t_s: f64) -> libc::timeval {
    let sec = t_s.floor();
    libc::timeval {
        tv_sec: sec as libc::time_t,
        tv_usec: ((t_s - sec) * 1e6) as libc::suseconds_t,
    }
}
