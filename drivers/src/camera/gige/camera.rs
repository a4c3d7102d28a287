//! One GigE Vision camera as a harvester uses it: open the control channel, fetch and parse the GenICam
//! XML named by the first URL register (GigE Vision 2.x, 28.x), read and write features through it, and
//! stream (SCDA/SCP registers, spec 28.x; AcquisitionStart through GenICam, SFNC).

use super::control::{ControlChannel, Timing};
use super::genicam::{NodeMap, Port, url};
use super::gvcp::{self, reg};
use super::stream::{Frame, StreamReceiver};
use super::{GigeError, Result};
use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

/// GenICam register access over a control channel: READREG/WRITEREG for aligned 4-byte registers,
/// READMEM/WRITEMEM otherwise (what spec 16.3-16.6 intend each command for).
struct GvcpPort<'a>(&'a ControlChannel);

fn addr32(a: u64) -> Result<u32> {
    u32::try_from(a)
        .map_err(|_| GigeError::GenIcam(format!("address 0x{a:x} is past the 32-bit GVCP space")))
}

impl Port for GvcpPort<'_> {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<()> {
        let a = addr32(address)?;
        if buf.len() == 4 && a % 4 == 0 {
            buf.copy_from_slice(&self.0.read_reg(a)?.to_be_bytes());
            Ok(())
        } else {
            self.0.read_mem(a, buf)
        }
    }

    fn write(&mut self, address: u64, data: &[u8]) -> Result<()> {
        let a = addr32(address)?;
        if data.len() == 4 && a % 4 == 0 {
            self.0
                .write_reg(a, u32::from_be_bytes([data[0], data[1], data[2], data[3]]))
        } else {
            self.0.write_mem(a, data)
        }
    }
}

/// An opened camera with its node map.
pub struct GigeCamera {
    control: ControlChannel,
    nodes: NodeMap,
}

impl GigeCamera {
    /// Connects to `address` (GVCP port 3956 unless given), takes control privilege (exclusive or
    /// shared control) and loads the GenICam XML.
    pub fn open(address: SocketAddr, exclusive: bool) -> Result<Self> {
        let mut control = ControlChannel::connect(address, Timing::default())?;
        control.take_control(exclusive)?;
        let mut raw = vec![0u8; 512];
        control.read_mem(reg::FIRST_URL, &mut raw)?;
        let end = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
        let u = url::LocalUrl::parse(&String::from_utf8_lossy(&raw[..end]))?;
        let mut xml = vec![0u8; u.length];
        control.read_mem(addr32(u.address)?, &mut xml)?;
        let nodes = NodeMap::parse(&url::xml_text(&u, &xml)?)?;
        Ok(Self { control, nodes })
    }

    /// The control channel (bootstrap registers directly).
    pub fn control(&self) -> &ControlChannel {
        &self.control
    }

    /// The GenICam node map.
    pub fn nodes(&self) -> &NodeMap {
        &self.nodes
    }

    pub fn get_int(&mut self, name: &str) -> Result<i64> {
        self.nodes.get_int(name, &mut GvcpPort(&self.control))
    }

    pub fn set_int(&mut self, name: &str, v: i64) -> Result<()> {
        self.nodes.set_int(name, v, &mut GvcpPort(&self.control))
    }

    pub fn get_float(&mut self, name: &str) -> Result<f64> {
        self.nodes.get_float(name, &mut GvcpPort(&self.control))
    }

    pub fn set_float(&mut self, name: &str, v: f64) -> Result<()> {
        self.nodes.set_float(name, v, &mut GvcpPort(&self.control))
    }

    pub fn get_enum(&mut self, name: &str) -> Result<String> {
        self.nodes.get_enum(name, &mut GvcpPort(&self.control))
    }

    pub fn set_enum(&mut self, name: &str, entry: &str) -> Result<()> {
        self.nodes
            .set_enum(name, entry, &mut GvcpPort(&self.control))
    }

    pub fn execute(&mut self, name: &str) -> Result<()> {
        self.nodes.execute(name, &mut GvcpPort(&self.control))
    }

    /// The exposure time in µs: SFNC `ExposureTime`, or the older `ExposureTimeAbs`.
    pub fn exposure_feature(&self) -> &'static str {
        if self.nodes.has("ExposureTime") {
            "ExposureTime"
        } else {
            "ExposureTimeAbs"
        }
    }

    /// Turns extended (64-bit) block ids on or off (GigE Vision 2.0 GVSP Configuration register,
    /// through SFNC's `GevGVSPExtendedIDMode` where the XML has it). The receiver reads either form.
    pub fn set_extended_ids(&mut self, on: bool) -> Result<()> {
        if self.nodes.has("GevGVSPExtendedIDMode") {
            return self.set_enum("GevGVSPExtendedIDMode", if on { "On" } else { "Off" });
        }
        let v = self.control.read_reg(reg::GVSP_CONFIG)?;
        let v = if on {
            v | gvcp::GVSP_CONFIG_64BIT_ID
        } else {
            v & !gvcp::GVSP_CONFIG_64BIT_ID
        };
        self.control.write_reg(reg::GVSP_CONFIG, v)
    }

    /// Sets up stream channel 0 towards a new local socket and starts continuous acquisition.
    pub fn start_stream(&mut self) -> Result<StreamReceiver> {
        let local_ip: IpAddr = self.control.local_addr()?.ip();
        let IpAddr::V4(v4) = local_ip else {
            return Err(GigeError::Other("GigE Vision streams to IPv4 only".into()));
        };
        let packet_size = if self.nodes.has("GevSCPSPacketSize") {
            self.get_int("GevSCPSPacketSize")? as usize
        } else {
            (self.control.read_reg(reg::SCP0_PACKET_SIZE)? & 0xFFFF) as usize
        };
        let payload = self.get_int("PayloadSize")?;
        let payload = usize::try_from(payload)
            .map_err(|_| GigeError::Other(format!("PayloadSize {payload}")))?;
        let caps = self.control.read_reg(reg::GVCP_CAPABILITY).unwrap_or(0);
        let resend = caps & gvcp::CAP_PACKET_RESEND != 0;
        let rx = StreamReceiver::bind(local_ip, self.control.peer(), packet_size, payload, resend)?;
        let port = rx.local_addr()?.port();
        self.control.write_reg(reg::SCP0_DEST_ADDR, u32::from(v4))?;
        self.control
            .write_reg(reg::SCP0_HOST_PORT, u32::from(port))?;
        if self.nodes.has("TLParamsLocked") {
            self.set_int("TLParamsLocked", 1)?;
        }
        if self.nodes.has("AcquisitionMode") {
            self.set_enum("AcquisitionMode", "Continuous")?;
        }
        self.execute("AcquisitionStart")?;
        Ok(rx)
    }

    /// Stops acquisition and closes the stream channel (port 0 disables it, spec 28.x SCP).
    pub fn stop_stream(&mut self) -> Result<()> {
        self.execute("AcquisitionStop")?;
        if self.nodes.has("TLParamsLocked") {
            self.set_int("TLParamsLocked", 0)?;
        }
        self.control.write_reg(reg::SCP0_HOST_PORT, 0)
    }

    /// Grabs `n` complete frames, each within `timeout`, handing each to `each`.
    pub fn grab(
        &mut self,
        n: usize,
        timeout: Duration,
        mut each: impl FnMut(&Frame),
    ) -> Result<StreamReceiverStats> {
        let mut rx = self.start_stream()?;
        let mut got = 0;
        let result = loop {
            if got == n {
                break Ok(());
            }
            match rx.next_frame(timeout) {
                Ok(f) => {
                    each(&f);
                    rx.recycle(f);
                    got += 1;
                }
                Err(e) => break Err(e),
            }
        };
        let stop = self.stop_stream();
        result?;
        stop?;
        Ok(rx.stats())
    }
}

/// The stream counters a grab returns.
pub type StreamReceiverStats = super::stream::StreamStats;
