//! The emulated camera's memory: the bootstrap registers (GigE Vision 2.x, chapter 28, table 28-1), the
//! stream channel 0 registers (28.x, SCP0 at 0x0D00), the feature registers the XML names, and the XML
//! itself. Reads and writes answer a GVCP status code on failure (spec table 15-3), never panic.

use super::pattern::Format;
use super::xml;
use drivers::camera::gige::gvcp::{self, reg, status};

/// Feature registers (device-specific space, after the bootstrap's 64 KiB).
pub mod feat {
    pub const BASE: u32 = 0x0001_0000;
    pub const WIDTH: u32 = BASE;
    pub const HEIGHT: u32 = BASE + 0x04;
    pub const OFFSET_X: u32 = BASE + 0x08;
    pub const OFFSET_Y: u32 = BASE + 0x0C;
    pub const SENSOR_WIDTH: u32 = BASE + 0x10;
    pub const SENSOR_HEIGHT: u32 = BASE + 0x14;
    pub const PIXEL_FORMAT: u32 = BASE + 0x18;
    pub const PAYLOAD_SIZE: u32 = BASE + 0x1C;
    pub const ACQUISITION_MODE: u32 = BASE + 0x20;
    pub const ACQUISITION_START: u32 = BASE + 0x24;
    pub const ACQUISITION_STOP: u32 = BASE + 0x28;
    pub const TRIGGER_SELECTOR: u32 = BASE + 0x2C;
    pub const TRIGGER_MODE: u32 = BASE + 0x30;
    pub const TRIGGER_SOURCE: u32 = BASE + 0x34;
    pub const TRIGGER_SOFTWARE: u32 = BASE + 0x38;
    pub const EXPOSURE_TIME: u32 = BASE + 0x3C;
    pub const GAIN: u32 = BASE + 0x40;
    pub const FRAME_RATE: u32 = BASE + 0x44;
    pub const TL_PARAMS_LOCKED: u32 = BASE + 0x48;
    /// Bytes of the feature space.
    pub const LEN: usize = 0x100;
}

/// Bytes of the bootstrap space modelled (up to and past SCP0).
const BOOT_LEN: usize = 0x1000;
/// Where the XML lives (named by the first URL register).
pub const XML_BASE: u32 = 0x0010_0000;
/// SCPS bit 0 (MSB-0): fire one test packet (spec 28.x "Stream Channel Packet Size").
const SCPS_FIRE_TEST: u32 = 0x8000_0000;
/// Heartbeat timeout at power-up, ms (spec 28.x: 3000 ms default).
const DEFAULT_HEARTBEAT_MS: u32 = 3000;

/// What a register write asks the device to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Effect {
    None,
    Start,
    Stop,
    Trigger,
    TestPacket,
    /// Timestamp Control's latch bit: copy the clock into the latched registers.
    LatchTimestamp,
}

/// The camera's start-up geometry and identity.
#[derive(Clone, Debug)]
pub struct Identity {
    pub model: String,
    pub serial: String,
    pub mac: [u8; 6],
    pub ip: std::net::Ipv4Addr,
    pub width: u32,
    pub height: u32,
    pub format: Format,
    pub fps: f32,
}

/// The register and memory map.
pub struct Memory {
    boot: Vec<u8>,
    feat: Vec<u8>,
    xml: Vec<u8>,
}

fn put_str(buf: &mut [u8], at: u32, len: usize, s: &str) {
    let b = s.as_bytes();
    let n = b.len().min(len - 1);
    buf[at as usize..at as usize + n].copy_from_slice(&b[..n]);
}

impl Memory {
    /// The power-up state (spec 28.x gives each register's reset value).
    pub fn new(id: &Identity) -> Self {
        let mut xml = xml::document(&id.model, id.width, id.height).into_bytes();
        let xml_len = xml.len();
        // READMEM moves multiples of 4 bytes (spec 16.5), so the last read may pass the XML's end.
        xml.resize(xml_len.div_ceil(4) * 4, 0);
        let mut m = Self {
            boot: vec![0; BOOT_LEN],
            feat: vec![0; feat::LEN],
            xml,
        };
        let mac = id.mac;
        let set = |m: &mut Self, a: u32, v: u32| m.put(a, v);
        set(&mut m, reg::VERSION, 0x0002_0000); // GigE Vision 2.0
        set(&mut m, reg::DEVICE_MODE, 0x8000_0000); // big-endian, transmitter class
        set(
            &mut m,
            reg::MAC_HIGH,
            u32::from(u16::from_be_bytes([mac[0], mac[1]])),
        );
        set(
            &mut m,
            reg::MAC_LOW,
            u32::from_be_bytes([mac[2], mac[3], mac[4], mac[5]]),
        );
        set(&mut m, reg::IP_CONFIG_OPTIONS, 0x0000_0006); // DHCP and LLA
        set(&mut m, reg::IP_CONFIG_CURRENT, 0x0000_0004); // LLA
        set(&mut m, reg::CURRENT_IP, u32::from(id.ip));
        set(&mut m, reg::SUBNET_MASK, 0xFF00_0000);
        put_str(&mut m.boot, reg::MANUFACTURER_NAME, 32, "Harvester");
        put_str(&mut m.boot, reg::MODEL_NAME, 32, &id.model);
        put_str(
            &mut m.boot,
            reg::DEVICE_VERSION,
            32,
            env!("CARGO_PKG_VERSION"),
        );
        put_str(
            &mut m.boot,
            reg::MANUFACTURER_INFO,
            48,
            "emulated by firmware_stub",
        );
        put_str(&mut m.boot, reg::SERIAL_NUMBER, 16, &id.serial);
        let url = format!("Local:{};{:x};{:x}", xml::FILE_NAME, XML_BASE, m.xml.len());
        put_str(&mut m.boot, reg::FIRST_URL, 512, &url);
        set(&mut m, reg::NUM_INTERFACES, 1);
        set(&mut m, reg::NUM_MESSAGE_CHANNELS, 0);
        set(&mut m, reg::NUM_STREAM_CHANNELS, 1);
        set(&mut m, reg::GVCP_CAPABILITY, gvcp::CAP_PACKET_RESEND);
        set(&mut m, reg::HEARTBEAT_TIMEOUT, DEFAULT_HEARTBEAT_MS);
        set(&mut m, reg::TIMESTAMP_FREQ_HIGH, 0);
        set(&mut m, reg::TIMESTAMP_FREQ_LOW, 1_000_000_000); // nanoseconds
        set(&mut m, reg::SCP0_PACKET_SIZE, 1500);
        set(&mut m, feat::WIDTH, id.width);
        set(&mut m, feat::HEIGHT, id.height);
        set(&mut m, feat::SENSOR_WIDTH, id.width);
        set(&mut m, feat::SENSOR_HEIGHT, id.height);
        set(&mut m, feat::PIXEL_FORMAT, id.format.pfnc());
        set(&mut m, feat::EXPOSURE_TIME, 10_000f32.to_bits());
        set(&mut m, feat::FRAME_RATE, id.fps.to_bits());
        m.update_payload();
        m
    }

    /// The first 248 bytes of the bootstrap, which a DISCOVERY_ACK carries (spec 16.1.2).
    pub fn discovery_payload(&self) -> &[u8] {
        &self.boot[..248]
    }

    fn region(&self, addr: u32, len: usize) -> Option<&[u8]> {
        let end = u64::from(addr) + len as u64;
        let (base, mem) = if end <= BOOT_LEN as u64 {
            (0, &self.boot)
        } else if addr >= feat::BASE && end <= u64::from(feat::BASE) + feat::LEN as u64 {
            (feat::BASE, &self.feat)
        } else if addr >= XML_BASE {
            (XML_BASE, &self.xml)
        } else {
            return None;
        };
        let at = (addr - base) as usize;
        mem.get(at..at + len)
    }

    fn region_mut(&mut self, addr: u32) -> Option<&mut [u8]> {
        if (addr as usize) + 4 <= BOOT_LEN {
            let a = addr as usize;
            self.boot.get_mut(a..a + 4)
        } else if addr >= feat::BASE {
            let a = (addr - feat::BASE) as usize;
            self.feat.get_mut(a..a + 4)
        } else {
            None
        }
    }

    /// READMEM: `len` bytes from `addr` (spec 16.5).
    pub fn read(&self, addr: u32, len: usize) -> Result<&[u8], u16> {
        self.region(addr, len).ok_or(status::INVALID_ADDRESS)
    }

    /// READREG: one aligned register (spec 16.3).
    pub fn get(&self, addr: u32) -> Result<u32, u16> {
        if !addr.is_multiple_of(4) {
            return Err(status::BAD_ALIGNMENT);
        }
        let b = self.read(addr, 4)?;
        Ok(u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// A register's value, 0 where it does not exist (for the device's own reads of its registers).
    pub fn value(&self, addr: u32) -> u32 {
        self.get(addr).unwrap_or(0)
    }

    /// A float feature register.
    pub fn float(&self, addr: u32) -> f32 {
        f32::from_bits(self.value(addr))
    }

    /// Stores a latched timestamp (ticks of the 1 GHz clock) in the Timestamp Value registers.
    pub fn latch_timestamp(&mut self, ticks: u64) {
        self.put(reg::TIMESTAMP_LATCHED_HIGH, (ticks >> 32) as u32);
        self.put(reg::TIMESTAMP_LATCHED_LOW, ticks as u32);
    }

    /// Whether the host turned extended (64-bit) block ids on.
    pub fn extended_ids(&self) -> bool {
        self.value(reg::GVSP_CONFIG) & gvcp::GVSP_CONFIG_64BIT_ID != 0
    }

    fn put(&mut self, addr: u32, v: u32) {
        if let Some(r) = self.region_mut(addr) {
            r.copy_from_slice(&v.to_be_bytes());
        }
    }

    fn update_payload(&mut self) {
        let bpp =
            Format::from_pfnc(self.value(feat::PIXEL_FORMAT)).map_or(1, |f| f.bytes_per_pixel());
        let size = self.value(feat::WIDTH) as usize * self.value(feat::HEIGHT) as usize * bpp;
        self.put(feat::PAYLOAD_SIZE, u32::try_from(size).unwrap_or(u32::MAX));
    }

    /// WRITEMEM (spec 16.6): the user name string, or whole registers one by one.
    pub fn write_mem(&mut self, addr: u32, data: &[u8]) -> Result<Vec<Effect>, u16> {
        let user = reg::USER_NAME as usize..reg::USER_NAME as usize + 16;
        let a = addr as usize;
        if a >= user.start && a + data.len() <= user.end {
            self.boot[a..a + data.len()].copy_from_slice(data);
            return Ok(vec![]);
        }
        if !addr.is_multiple_of(4) || !data.len().is_multiple_of(4) {
            return Err(status::BAD_ALIGNMENT);
        }
        let mut effects = Vec::new();
        for (i, c) in data.chunks_exact(4).enumerate() {
            let at = addr
                .checked_add(4 * i as u32)
                .ok_or(status::INVALID_ADDRESS)?;
            effects.push(self.set(at, u32::from_be_bytes([c[0], c[1], c[2], c[3]]))?);
        }
        Ok(effects)
    }

    /// WRITEREG of one register (spec 16.4), with the checks a real device makes. The privilege register
    /// is the GVCP server's business; here it is only stored.
    pub fn set(&mut self, addr: u32, v: u32) -> Result<Effect, u16> {
        if !addr.is_multiple_of(4) {
            return Err(status::BAD_ALIGNMENT);
        }
        let sensor_w = self.value(feat::SENSOR_WIDTH);
        let sensor_h = self.value(feat::SENSOR_HEIGHT);
        let fits = |size: u32, offset: u32, sensor: u32| {
            size >= 1 && u64::from(size) + u64::from(offset) <= u64::from(sensor)
        };
        let ok = match addr {
            reg::CCP | reg::HEARTBEAT_TIMEOUT | reg::GVCP_CONFIG => true,
            reg::GVSP_CONFIG => v & !gvcp::GVSP_CONFIG_64BIT_ID == 0,
            reg::TIMESTAMP_CONTROL => {
                return Ok(if v & gvcp::TIMESTAMP_LATCH != 0 {
                    Effect::LatchTimestamp
                } else {
                    Effect::None
                });
            }
            reg::SCP0_HOST_PORT | reg::SCP0_PACKET_DELAY | reg::SCP0_DEST_ADDR => true,
            reg::SCP0_PACKET_SIZE => {
                let size = v & 0xFFFF;
                if !(576..=9000).contains(&size) {
                    return Err(status::INVALID_PARAMETER);
                }
                self.put(addr, size);
                return Ok(if v & SCPS_FIRE_TEST != 0 {
                    Effect::TestPacket
                } else {
                    Effect::None
                });
            }
            feat::WIDTH => fits(v, self.value(feat::OFFSET_X), sensor_w),
            feat::HEIGHT => fits(v, self.value(feat::OFFSET_Y), sensor_h),
            feat::OFFSET_X => fits(self.value(feat::WIDTH), v, sensor_w),
            feat::OFFSET_Y => fits(self.value(feat::HEIGHT), v, sensor_h),
            feat::PIXEL_FORMAT => Format::from_pfnc(v).is_some(),
            feat::ACQUISITION_MODE | feat::TRIGGER_MODE | feat::TL_PARAMS_LOCKED => v <= 1,
            feat::TRIGGER_SELECTOR | feat::TRIGGER_SOURCE => v == 0,
            feat::EXPOSURE_TIME => (10.0..=1e6).contains(&f32::from_bits(v)),
            feat::GAIN => (0.0..=24.0).contains(&f32::from_bits(v)),
            feat::FRAME_RATE => (0.1..=1000.0).contains(&f32::from_bits(v)),
            feat::ACQUISITION_START => return Ok(Effect::Start),
            feat::ACQUISITION_STOP => return Ok(Effect::Stop),
            feat::TRIGGER_SOFTWARE => return Ok(Effect::Trigger),
            _ => {
                return Err(if self.get(addr).is_ok() {
                    status::WRITE_PROTECT
                } else {
                    status::INVALID_ADDRESS
                });
            }
        };
        if !ok {
            return Err(status::INVALID_PARAMETER);
        }
        self.put(addr, v);
        if matches!(addr, feat::WIDTH | feat::HEIGHT | feat::PIXEL_FORMAT) {
            self.update_payload();
        }
        Ok(Effect::None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn memory() -> Memory {
        Memory::new(&Identity {
            model: "M".into(),
            serial: "1".into(),
            mac: [2, 0, 0, 0, 0, 1],
            ip: std::net::Ipv4Addr::LOCALHOST,
            width: 64,
            height: 32,
            format: Format::Mono8,
            fps: 10.0,
        })
    }

    #[test]
    fn the_first_url_names_the_xml() {
        let m = memory();
        let url = m.read(reg::FIRST_URL, 512).unwrap();
        let end = url.iter().position(|&b| b == 0).unwrap();
        let u = drivers::camera::gige::genicam::url::LocalUrl::parse(
            std::str::from_utf8(&url[..end]).unwrap(),
        )
        .unwrap();
        let xml = m.read(u.address as u32, u.length).unwrap();
        assert!(
            std::str::from_utf8(xml)
                .unwrap()
                .contains("RegisterDescription")
        );
        assert_eq!(m.read(XML_BASE, u.length + 4), Err(status::INVALID_ADDRESS));
    }

    #[test]
    fn bad_writes_are_refused_with_a_status() {
        let mut m = memory();
        assert_eq!(m.set(feat::WIDTH, 65), Err(status::INVALID_PARAMETER));
        assert_eq!(m.set(feat::WIDTH, 0), Err(status::INVALID_PARAMETER));
        assert_eq!(m.set(feat::PAYLOAD_SIZE, 1), Err(status::WRITE_PROTECT));
        assert_eq!(m.set(0x0800_0000, 1), Err(status::INVALID_ADDRESS));
        assert_eq!(m.set(feat::WIDTH + 1, 1), Err(status::BAD_ALIGNMENT));
        assert_eq!(m.get(0xFFFF_FFFC), Err(status::INVALID_ADDRESS));
        assert_eq!(m.set(feat::WIDTH, 32), Ok(Effect::None));
        assert_eq!(m.value(feat::PAYLOAD_SIZE), 32 * 32);
        assert_eq!(m.set(feat::PIXEL_FORMAT, 0x0218_0014), Ok(Effect::None));
        assert_eq!(m.value(feat::PAYLOAD_SIZE), 32 * 32 * 3);
        assert_eq!(
            m.set(reg::SCP0_PACKET_SIZE, 100),
            Err(status::INVALID_PARAMETER)
        );
    }
}
