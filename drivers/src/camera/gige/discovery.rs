//! Device discovery: DISCOVERY_CMD and its ack (GigE Vision 2.x, 16.1.1), sent to one given address
//! (unicast discovery, allowed by the spec) or to a broadcast address the caller chooses.

use super::gvcp::{self, code};
use super::{GigeError, Result};
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// What a DISCOVERY_ACK says about a device (spec 16.1.2, the first 248 bytes of the bootstrap).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct DeviceInfo {
    /// Where it answered from.
    pub address: SocketAddr,
    pub spec_version: (u16, u16),
    pub mac: [u8; 6],
    pub ip: Ipv4Addr,
    pub manufacturer: String,
    pub model: String,
    pub device_version: String,
    pub serial: String,
    pub user_name: String,
}

impl DeviceInfo {
    /// Parses a DISCOVERY_ACK payload.
    pub fn parse(address: SocketAddr, p: &[u8]) -> Result<Self> {
        if p.len() < 248 {
            return Err(GigeError::Malformed(format!(
                "DISCOVERY_ACK of {} bytes, needs 248",
                p.len()
            )));
        }
        let text = |at: usize, len: usize| {
            let field = &p[at..at + len];
            let end = field.iter().position(|&b| b == 0).unwrap_or(len);
            String::from_utf8_lossy(&field[..end]).trim().to_string()
        };
        let mut mac = [0; 6];
        mac.copy_from_slice(&p[10..16]);
        Ok(Self {
            address,
            spec_version: (gvcp::be16(p, 0), gvcp::be16(p, 2)),
            mac,
            ip: Ipv4Addr::from(gvcp::be32(p, 36)),
            manufacturer: text(72, 32),
            model: text(104, 32),
            device_version: text(136, 32),
            serial: text(216, 16),
            user_name: text(232, 16),
        })
    }
}

/// Sends DISCOVERY_CMD to `target` (port 3956 unless given) and collects the acks for `wait`.
pub fn discover(target: SocketAddr, wait: Duration) -> Result<Vec<DeviceInfo>> {
    let socket = UdpSocket::bind(SocketAddr::from((Ipv4Addr::UNSPECIFIED, 0)))?;
    if let SocketAddr::V4(v4) = target
        && v4.ip().is_broadcast()
    {
        socket.set_broadcast(true)?;
    }
    let raw = gvcp::encode_cmd(gvcp::FLAG_ACK_REQUIRED, code::DISCOVERY_CMD, 1, &[]);
    socket.send_to(&raw, target)?;
    let deadline = Instant::now() + wait;
    let mut found: Vec<DeviceInfo> = Vec::new();
    let mut buf = [0u8; 1500];
    while let Some(left) = deadline
        .checked_duration_since(Instant::now())
        .filter(|d| !d.is_zero())
    {
        socket.set_read_timeout(Some(left))?;
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                break;
            }
            Err(e) => return Err(e.into()),
        };
        let Ok(ack) = gvcp::parse_ack(&buf[..n]) else {
            continue;
        };
        if ack.answer != code::DISCOVERY_ACK || ack.status != 0 {
            continue;
        }
        if let Ok(info) = DeviceInfo::parse(from, ack.payload)
            && !found.iter().any(|d| d.address == info.address)
        {
            found.push(info);
        }
    }
    Ok(found)
}
