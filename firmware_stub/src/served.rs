//! A far end served from a thread of the host's own process on a pty of its own (the embedded arm
//! controller, the embedded CAN drives): the pty's path for the host's driver to open, the flag that
//! stops the serving loop, and the loop's thread, joined when the holder is shut down or dropped.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// A serving loop's thread on the pty at `path`; stopped when dropped.
pub struct Served<T: Default> {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<anyhow::Result<T>>>,
    /// What the loop is, for the error of a thread that panicked.
    what: &'static str,
}

impl<T: Default> Served<T> {
    /// `thread` runs the loop until `stop` is set.
    pub fn new(
        path: PathBuf,
        stop: Arc<AtomicBool>,
        thread: JoinHandle<anyhow::Result<T>>,
        what: &'static str,
    ) -> Self {
        Self {
            path,
            stop,
            thread: Some(thread),
            what,
        }
    }

    /// The pty's device, for the host's driver to open.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Stops serving; what the loop returned, or the error that ended it early.
    pub fn shutdown(mut self) -> anyhow::Result<T> {
        self.finish()
    }

    fn finish(&mut self) -> anyhow::Result<T> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            None => Ok(T::default()),
            Some(Ok(result)) => result,
            Some(Err(_)) => anyhow::bail!("the {}'s thread panicked", self.what),
        }
    }
}

impl<T: Default> Drop for Served<T> {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}
