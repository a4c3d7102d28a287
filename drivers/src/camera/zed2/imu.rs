//! The ZED 2's sensor MCU reports: one codec for both ends (the driver decodes, the emulator
//! encodes), as `drivers::arm::protocol` is for the arm.
//!
//! The MCU is a USB HID device with numbered reports (Stereolabs' `zed-open-capture`,
//! `sensorcapture_def.hpp`, read as the reference for the layout; the code here is ours):
//! - input report 0x01, the sensor data, [`REPORT_LEN`] bytes, packed little-endian: report id,
//!   IMU-not-valid flag, timestamp (u64, MCU ticks of [`TICK_NS`] ns), gyroscope x y z and
//!   accelerometer x y z (i16), frame-sync flag, sync-capable flag, frame-sync count (u32), IMU
//!   temperature (i16, 0.01 degC), magnetometer status and x y z (i16), moving flag and count (u32),
//!   falling flag and count (u32), environment status, temperature (i16, 0.01 degC), pressure (u32),
//!   humidity (u32), left and right image sensor temperatures (i16, 0.01 degC);
//! - feature report 0x32, the stream status: written `[0x32, 1]` to start the stream, `[0x32, 0]`
//!   to stop it; read back as `[0x32, status]`;
//! - feature report 0x21, a request: `[0x21, 0xF2]` is the host's keep-alive ping, which the MCU
//!   wants about once a second and at least every [`KEEP_ALIVE`] or it stops streaming.
//!
//! The scales are the reference's: accelerometer +-8 g over the i16 range with g = 9.8189 m/s^2,
//! gyroscope +-1000 deg/s, magnetometer 1/16 uT, temperatures 0.01 degC; pressure and humidity
//! changed with MCU firmware 3.9 (0.0001 hPa and 0.01 %rH; before: 0.01 hPa and 1/1024 %rH).
//! Here everything comes out in SI units: m/s^2, rad/s, tesla, pascal (and degC, %rH).

use std::time::Duration;

/// Input report id of the sensor data.
pub const REPORT_SENSOR_DATA: u8 = 0x01;
/// Feature report id of a request ([`CMD_PING`]).
pub const REPORT_REQUEST: u8 = 0x21;
/// Feature report id of the stream status.
pub const REPORT_STREAM_STATUS: u8 = 0x32;
/// The keep-alive request.
pub const CMD_PING: u8 = 0xF2;
/// The sensor data report's length, report id included.
pub const REPORT_LEN: usize = 62;
/// One MCU timestamp tick.
pub const TICK_NS: f64 = 39_062.5;
/// The rate the MCU sends sensor reports at.
pub const RATE_HZ: f64 = 400.0;
/// The longest the MCU streams without a ping (the reference: "each second (before 6 seconds)").
pub const KEEP_ALIVE: Duration = Duration::from_secs(6);

/// The reference's gravity, the accelerometer's unit scale (8 g over 32768).
pub const GRAVITY: f64 = 9.8189;
pub const ACCEL_SCALE: f64 = GRAVITY * 8.0 / 32768.0;
/// rad/s per LSB (1000 deg/s over 32768).
pub const GYRO_SCALE: f64 = 1000.0 / 32768.0 * std::f64::consts::PI / 180.0;
/// tesla per LSB (1/16 uT).
pub const MAG_SCALE: f64 = 1e-6 / 16.0;
/// degC per LSB.
pub const TEMP_SCALE: f64 = 0.01;
/// The temperature an absent sensor reports (-273.15 degC).
pub const TEMP_NOT_VALID: i16 = -27315;

/// Status of the magnetometer and environment fields (the reference's NOT_PRESENT, OLD_VAL,
/// NEW_VAL): a report carries a new reading only every few reports (the sensors sample slower).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Reading {
    #[default]
    Absent,
    Old,
    New,
}

impl Reading {
    fn code(self) -> u8 {
        match self {
            Reading::Absent => 0,
            Reading::Old => 1,
            Reading::New => 2,
        }
    }

    fn from_code(field: &'static str, c: u8) -> Result<Self, ReportError> {
        match c {
            0 => Ok(Reading::Absent),
            1 => Ok(Reading::Old),
            2 => Ok(Reading::New),
            v => Err(ReportError::Field { field, value: v }),
        }
    }
}

/// One sensor data report as sent, in the MCU's raw units.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RawReport {
    pub imu_valid: bool,
    /// MCU ticks ([`TICK_NS`]).
    pub timestamp: u64,
    pub gyro: [i16; 3],
    pub accel: [i16; 3],
    /// This sample is the one taken at a video frame's start.
    pub frame_sync: bool,
    pub sync_capable: bool,
    /// Video frames the MCU has seen start.
    pub frame_sync_count: u32,
    pub imu_temp: i16,
    pub mag_status: Reading,
    pub mag: [i16; 3],
    pub moving: bool,
    pub moving_count: u32,
    pub falling: bool,
    pub falling_count: u32,
    pub env_status: Reading,
    pub env_temp: i16,
    pub pressure: u32,
    pub humidity: u32,
    pub temp_left: i16,
    pub temp_right: i16,
}

/// Why a report was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ReportError {
    #[error("a {got}-byte sensor report where the ZED 2's MCU sends {want} bytes")]
    Length { got: usize, want: usize },
    #[error("report id {got:#04x} where {want:#04x} was expected")]
    Id { got: u8, want: u8 },
    #[error("sensor report field {field}: {value} is not 0, 1 or 2")]
    Field { field: &'static str, value: u8 },
    /// A flag byte other than 0 or 1: refused rather than read as true, so that a report means
    /// one thing (and re-encodes to the bytes it came from).
    #[error("sensor report flag {field}: {value} is not 0 or 1")]
    Flag { field: &'static str, value: u8 },
    #[error("a {got}-byte feature report (at least 2: id and value)")]
    Feature { got: usize },
    #[error("feature report {id:#04x} {value:#04x}: not a stream status or a ping")]
    UnknownFeature { id: u8, value: u8 },
}

/// Little-endian field cursor over a report.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (h, t) = self.0.split_at(N);
        self.0 = t;
        h.try_into().unwrap_or([0; N])
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn flag(&mut self, field: &'static str) -> Result<bool, ReportError> {
        match self.u8() {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(ReportError::Flag { field, value }),
        }
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn vec3(&mut self) -> [i16; 3] {
        [self.i16(), self.i16(), self.i16()]
    }
}

impl RawReport {
    /// The report as the MCU sends it (report id first).
    pub fn encode(&self) -> [u8; REPORT_LEN] {
        let mut out = Vec::with_capacity(REPORT_LEN);
        out.push(REPORT_SENSOR_DATA);
        out.push(u8::from(!self.imu_valid));
        out.extend_from_slice(&self.timestamp.to_le_bytes());
        for v in self.gyro.iter().chain(&self.accel) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.push(u8::from(self.frame_sync));
        out.push(u8::from(self.sync_capable));
        out.extend_from_slice(&self.frame_sync_count.to_le_bytes());
        out.extend_from_slice(&self.imu_temp.to_le_bytes());
        out.push(self.mag_status.code());
        for v in &self.mag {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.push(u8::from(self.moving));
        out.extend_from_slice(&self.moving_count.to_le_bytes());
        out.push(u8::from(self.falling));
        out.extend_from_slice(&self.falling_count.to_le_bytes());
        out.push(self.env_status.code());
        out.extend_from_slice(&self.env_temp.to_le_bytes());
        out.extend_from_slice(&self.pressure.to_le_bytes());
        out.extend_from_slice(&self.humidity.to_le_bytes());
        out.extend_from_slice(&self.temp_left.to_le_bytes());
        out.extend_from_slice(&self.temp_right.to_le_bytes());
        let mut fixed = [0u8; REPORT_LEN];
        fixed.copy_from_slice(&out);
        fixed
    }

    /// One report as hidraw's read() returns it: exactly [`REPORT_LEN`] bytes, id 0x01.
    pub fn decode(b: &[u8]) -> Result<Self, ReportError> {
        if b.len() != REPORT_LEN {
            return Err(ReportError::Length {
                got: b.len(),
                want: REPORT_LEN,
            });
        }
        if b[0] != REPORT_SENSOR_DATA {
            return Err(ReportError::Id {
                got: b[0],
                want: REPORT_SENSOR_DATA,
            });
        }
        let mut r = Reader(&b[1..]);
        let imu_valid = !r.flag("imu_not_valid")?;
        let timestamp = r.u64();
        let gyro = r.vec3();
        let accel = r.vec3();
        let frame_sync = r.flag("frame_sync")?;
        let sync_capable = r.flag("sync_capable")?;
        let frame_sync_count = r.u32();
        let imu_temp = r.i16();
        let mag_status = Reading::from_code("magnetometer status", r.u8())?;
        let mag = r.vec3();
        let moving = r.flag("moving")?;
        let moving_count = r.u32();
        let falling = r.flag("falling")?;
        let falling_count = r.u32();
        let env_status = Reading::from_code("environment status", r.u8())?;
        Ok(Self {
            imu_valid,
            timestamp,
            gyro,
            accel,
            frame_sync,
            sync_capable,
            frame_sync_count,
            imu_temp,
            mag_status,
            mag,
            moving,
            moving_count,
            falling,
            falling_count,
            env_status,
            env_temp: r.i16(),
            pressure: r.u32(),
            humidity: r.u32(),
            temp_left: r.i16(),
            temp_right: r.i16(),
        })
    }
}

/// The MCU firmware's units of pressure and humidity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scales {
    /// Pa per LSB.
    pub pressure: f64,
    /// %rH per LSB.
    pub humidity: f64,
}

impl Scales {
    /// For the MCU's USB release (bcdDevice: major in the high byte): 3.9 changed the units.
    pub fn for_firmware(bcd: u16) -> Self {
        if bcd >= 0x0309 {
            Self {
                pressure: 0.0001 * 100.0,
                humidity: 0.01,
            }
        } else {
            Self {
                pressure: 0.01 * 100.0,
                humidity: 1.0 / 1024.0,
            }
        }
    }
}

/// The barometer's reading.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Environment {
    pub temperature_c: f64,
    pub pressure_pa: f64,
    pub humidity_pct: f64,
}

/// One report in SI units.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ImuSample {
    /// MCU time, ns since the MCU started.
    pub mcu_ns: u64,
    /// Specific force, m/s^2.
    pub accel: [f64; 3],
    /// Angular velocity, rad/s.
    pub gyro: [f64; 3],
    pub imu_temperature_c: f64,
    /// A new magnetometer reading, tesla.
    pub magnetic: Option<[f64; 3]>,
    /// A new barometer reading.
    pub environment: Option<Environment>,
    /// The image sensors' temperatures (left, right), degC, read with the environment.
    pub sensor_temperatures_c: Option<[f64; 2]>,
    /// The frame-sync count when this sample was taken at a video frame's start.
    pub frame_sync: Option<u32>,
    pub valid: bool,
}

fn scale3(v: [i16; 3], s: f64) -> [f64; 3] {
    v.map(|x| f64::from(x) * s)
}

/// `v / scale` rounded to the nearest raw value, saturated at the i16 range.
pub fn quantise(v: f64, scale: f64) -> i16 {
    (v / scale)
        .round()
        .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

impl RawReport {
    /// The report in SI units.
    pub fn to_si(&self, scales: &Scales) -> ImuSample {
        let new_env = self.env_status == Reading::New;
        ImuSample {
            mcu_ns: (self.timestamp as f64 * TICK_NS).round() as u64,
            accel: scale3(self.accel, ACCEL_SCALE),
            gyro: scale3(self.gyro, GYRO_SCALE),
            imu_temperature_c: f64::from(self.imu_temp) * TEMP_SCALE,
            magnetic: (self.mag_status == Reading::New).then(|| scale3(self.mag, MAG_SCALE)),
            environment: new_env.then(|| Environment {
                temperature_c: f64::from(self.env_temp) * TEMP_SCALE,
                pressure_pa: f64::from(self.pressure) * scales.pressure,
                humidity_pct: f64::from(self.humidity) * scales.humidity,
            }),
            sensor_temperatures_c: (new_env
                && self.temp_left != TEMP_NOT_VALID
                && self.temp_right != TEMP_NOT_VALID)
                .then(|| {
                    [
                        f64::from(self.temp_left) * TEMP_SCALE,
                        f64::from(self.temp_right) * TEMP_SCALE,
                    ]
                }),
            frame_sync: self.frame_sync.then_some(self.frame_sync_count),
            valid: self.imu_valid,
        }
    }
}

/// A feature report the host writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Feature {
    /// Start (true) or stop the stream.
    Stream(bool),
    Ping,
}

impl Feature {
    pub fn encode(self) -> [u8; 2] {
        match self {
            Feature::Stream(on) => [REPORT_STREAM_STATUS, u8::from(on)],
            Feature::Ping => [REPORT_REQUEST, CMD_PING],
        }
    }

    /// A written feature report (id first; bytes after the second are ignored, as hidapi sends
    /// the caller's whole buffer).
    pub fn decode(b: &[u8]) -> Result<Self, ReportError> {
        match b {
            [REPORT_STREAM_STATUS, v @ (0 | 1), ..] => Ok(Feature::Stream(*v == 1)),
            [REPORT_REQUEST, CMD_PING, ..] => Ok(Feature::Ping),
            [id, value, ..] => Err(ReportError::UnknownFeature {
                id: *id,
                value: *value,
            }),
            _ => Err(ReportError::Feature { got: b.len() }),
        }
    }
}

/// The stream status read back with a get-feature of 0x32: whether the MCU streams.
pub fn decode_stream_status(b: &[u8]) -> Result<bool, ReportError> {
    match b {
        [REPORT_STREAM_STATUS, v, ..] => Ok(*v == 1),
        [id, _, ..] => Err(ReportError::Id {
            got: *id,
            want: REPORT_STREAM_STATUS,
        }),
        _ => Err(ReportError::Feature { got: b.len() }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> RawReport {
        RawReport {
            imu_valid: true,
            timestamp: 0x0102_0304_0506_0708,
            gyro: [1, -2, 300],
            accel: [-4096, 0, 4096],
            frame_sync: true,
            sync_capable: true,
            frame_sync_count: 77,
            imu_temp: 3120,
            mag_status: Reading::New,
            mag: [-800, 160, 16],
            moving: true,
            moving_count: 5,
            falling: false,
            falling_count: 0,
            env_status: Reading::New,
            env_temp: 2550,
            pressure: 10_132_500,
            humidity: 4500,
            temp_left: 4000,
            temp_right: TEMP_NOT_VALID,
        }
    }

    #[test]
    fn a_report_round_trips_and_its_fields_sit_where_the_mcu_puts_them() {
        let r = sample();
        let b = r.encode();
        assert_eq!(RawReport::decode(&b), Ok(r));
        assert_eq!(b[0], REPORT_SENSOR_DATA);
        assert_eq!(b[1], 0, "valid IMU data: not-valid flag 0");
        assert_eq!(&b[2..10], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(&b[14..16], &300i16.to_le_bytes(), "gyro z");
        assert_eq!(&b[16..18], &(-4096i16).to_le_bytes(), "accel x");
        assert_eq!(&b[24..28], &77u32.to_le_bytes(), "frame sync count");
        assert_eq!(b[30], 2, "magnetometer status");
        assert_eq!(b[47], 2, "environment status");
        assert_eq!(&b[50..54], &10_132_500u32.to_le_bytes(), "pressure");
        assert_eq!(&b[60..62], &TEMP_NOT_VALID.to_le_bytes(), "right sensor");
    }

    #[test]
    fn si_units_follow_the_scales() {
        let s = sample().to_si(&Scales::for_firmware(0x0309));
        assert!((s.accel[2] - 9.8189).abs() < 1e-9, "4096 LSB is 1 g");
        assert!(
            (s.gyro[2] - 300.0 * 1000.0 / 32768.0 * std::f64::consts::PI / 180.0).abs() < 1e-12
        );
        let m = s.magnetic.unwrap();
        for (got, want) in m.iter().zip([-50e-6, 10e-6, 1e-6]) {
            assert!((got - want).abs() < 1e-15, "{m:?}");
        }
        let env = s.environment.unwrap();
        assert!((env.pressure_pa - 101_325.0).abs() < 1e-6, "{env:?}");
        assert!((env.humidity_pct - 45.0).abs() < 1e-9);
        assert_eq!(
            s.sensor_temperatures_c, None,
            "the right sensor reports none"
        );
        assert_eq!(s.frame_sync, Some(77));
        assert_eq!(
            s.mcu_ns,
            (0x0102_0304_0506_0708u64 as f64 * TICK_NS).round() as u64
        );
        let old = sample()
            .to_si(&Scales::for_firmware(0x0308))
            .environment
            .unwrap();
        assert!(
            (old.pressure_pa - 10_132_500.0).abs() < 1e-3,
            "0.01 hPa before 3.9"
        );
        assert_eq!(quantise(9.8189, ACCEL_SCALE), 4096);
        assert_eq!(quantise(1e9, ACCEL_SCALE), i16::MAX);
    }

    #[test]
    fn bad_reports_are_named() {
        let b = sample().encode();
        let e = RawReport::decode(&b[..61]).unwrap_err();
        assert_eq!(e, ReportError::Length { got: 61, want: 62 });
        assert!(e.to_string().contains("61-byte sensor report"), "{e}");
        let mut long = b.to_vec();
        long.push(0);
        assert!(RawReport::decode(&long).is_err());
        let mut id = b;
        id[0] = 0x32;
        assert!(
            RawReport::decode(&id)
                .unwrap_err()
                .to_string()
                .contains("0x32")
        );
        let mut status = b;
        status[30] = 9;
        assert!(
            RawReport::decode(&status)
                .unwrap_err()
                .to_string()
                .contains("magnetometer status: 9")
        );
        // A flag byte other than 0 or 1 (found by the fuzz target: 7 was read as true and
        // re-encoded as 1).
        let mut flag = b;
        flag[23] = 7;
        assert_eq!(
            RawReport::decode(&flag).unwrap_err(),
            ReportError::Flag {
                field: "sync_capable",
                value: 7
            }
        );
    }

    #[test]
    fn feature_reports() {
        for f in [Feature::Stream(true), Feature::Stream(false), Feature::Ping] {
            assert_eq!(Feature::decode(&f.encode()), Ok(f));
        }
        assert_eq!(Feature::Stream(true).encode(), [0x32, 1]);
        assert_eq!(Feature::Ping.encode(), [0x21, 0xF2]);
        assert!(Feature::decode(&[0x32]).is_err());
        assert!(Feature::decode(&[0x21, 0x01]).is_err());
        assert_eq!(decode_stream_status(&[0x32, 1, 0, 0]), Ok(true));
        assert!(decode_stream_status(&[0x21, 1]).is_err());
    }
}
