//! Real-time scheduling of the calling thread (POSIX `SCHED_FIFO`), for the loops whose timing is
//! their job: the CANopen master's cycle (a SYNC every period, the RPDOs before it, the TPDOs read
//! back before the next) and the emulated drives, which stand for hardware that does not pause when
//! the host is busy. A normal-priority thread on a loaded host stalls for tens of milliseconds,
//! beyond a 4 ms cycle and the margin of a 100 ms heartbeat; a `SCHED_FIFO` thread runs as soon as
//! it is runnable. Both loops block in `poll` between frames, so they never spin at this priority.
//!
//! Without the privilege (`CAP_SYS_NICE`, or an `RLIMIT_RTPRIO` that allows it) the thread keeps its
//! normal priority and the caller is told why. No crate of the field wraps `pthread_setschedparam`
//! (nix does not); libc's binding is called directly.

/// The priority the CAN cycle and the emulated drives ask for: above interrupt threads' default
/// (50) would starve the kernel's own; below it, above every normal-priority thread.
pub const CYCLE_PRIORITY: i32 = 40;

/// Puts the calling thread on `SCHED_FIFO` at `priority` (1..=99); why not, if it could not.
pub fn fifo(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread, and param outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "real-time priority {priority} refused: {}",
            std::io::Error::from_raw_os_error(rc)
        ))
    }
}
