//! GigE Vision cameras: our own client of the GigE Vision 2.x protocols.
//!
//! No maintained Rust crate speaks GigE Vision well, so the protocols are written here, on `std` UDP
//! sockets (one blocking socket per channel and a heartbeat thread are all a harvester needs):
//!
//! - [`gvcp`]: the control protocol's packets (GigE Vision spec, chapter 15 "GVCP" and 16 "GVCP commands");
//! - [`control`]: a control channel to one camera: request ids, retries, PENDING_ACK, privilege and the
//!   heartbeat that keeps it (spec 15.3, 16.x; bootstrap registers in chapter 28);
//! - [`discovery`]: DISCOVERY_CMD to a given address (spec 16.1.1);
//! - [`genicam`]: the camera's GenICam XML, fetched from its first URL register, and the evaluation of the
//!   nodes a harvester needs. `cameleon-genapi` was checked and not used: its parser panics on malformed
//!   XML (over a hundred `unwrap`/`expect` sites) and its dependencies are several majors behind;
//! - [`gvsp`]: the stream protocol's packets (spec chapter 24 "GVSP", 25 "payload types");
//! - [`stream`]: reception into reused buffers, frame assembly by block id, PACKETRESEND (spec 16.7)
//!   and missing-packet accounting; an incomplete frame is counted and never delivered as good;
//! - [`pixel`] and [`bayer`]: pixel formats (PFNC) to RGB;
//! - [`camera`]: a camera as a harvester uses it: open, features, stream, grab;
//! - [`session`]: a streaming camera that is reported lost and reconnected when it answers again;
//! - [`stereo`]: two cameras triggered together, frames paired by timestamp, as a `StereoCamera`.

pub mod bayer;
pub mod camera;
pub mod control;
pub mod discovery;
pub mod genicam;
pub mod gvcp;
pub mod gvsp;
pub mod pixel;
pub mod session;
pub mod stereo;
pub mod stream;

pub use camera::GigeCamera;
pub use discovery::{DeviceInfo, discover};
pub use session::{Session, Setting};
pub use stereo::GigeStereo;
pub use stream::{Frame, StreamStats};

/// A camera's address as people write it: `IP` or `IP:port`, GVCP's port 3956 by default (spec 15.1).
pub fn parse_address(s: &str) -> std::result::Result<std::net::SocketAddr, String> {
    use std::net::ToSocketAddrs;
    let with_port = if s.contains(':') {
        s.to_string()
    } else {
        format!("{s}:{}", gvcp::GVCP_PORT)
    };
    with_port
        .to_socket_addrs()
        .map_err(|e| format!("address {s:?}: {e}"))?
        .find(std::net::SocketAddr::is_ipv4)
        .ok_or_else(|| format!("address {s:?}: no IPv4 address"))
}

/// Why a GigE Vision operation failed.
#[derive(Debug, thiserror::Error)]
pub enum GigeError {
    #[error("network I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("no answer from {0} after {1} tries")]
    NoAnswer(std::net::SocketAddr, u32),
    #[error("camera in use: {0}")]
    InUse(String),
    #[error("camera lost: {0}")]
    Lost(String),
    #[error("camera refused {command}: status 0x{status:04x} ({name})")]
    Status {
        command: &'static str,
        status: u16,
        name: &'static str,
    },
    #[error("malformed packet: {0}")]
    Malformed(String),
    #[error("GenICam: {0}")]
    GenIcam(String),
    #[error("{0}")]
    Other(String),
}

/// Result of a GigE Vision operation.
pub type Result<T> = std::result::Result<T, GigeError>;
