//! The ZED 2 sensor MCU's reports as `drivers::camera::zed2::imu` reads them, on arbitrary bytes.
//!
//! Properties: decoding never panics; a sensor report is accepted only at exactly its 62 bytes
//! with id 0x01, and encoding what was decoded gives those same bytes (no field is lost or
//! invented); its SI values are finite; a feature report is accepted only as a stream status
//! (0 or 1) or the ping, and re-encodes to its first two bytes.
#![no_main]

use drivers::camera::zed2::imu::{self, Feature, RawReport, Scales};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(r) = RawReport::decode(data) {
        assert_eq!(data.len(), imu::REPORT_LEN);
        assert_eq!(data[0], imu::REPORT_SENSOR_DATA);
        assert_eq!(&r.encode()[..], data, "the report does not round-trip");
        for firmware in [0x0308, 0x0309] {
            let s = r.to_si(&Scales::for_firmware(firmware));
            assert!(s.accel.iter().chain(&s.gyro).all(|v| v.is_finite()));
            assert!(s.environment.is_none_or(|e| e.pressure_pa.is_finite() && e.pressure_pa >= 0.0));
        }
    }
    if let Ok(f) = Feature::decode(data) {
        assert_eq!(&f.encode()[..], &data[..2], "the feature report does not round-trip");
    }
    if let Ok(on) = imu::decode_stream_status(data) {
        assert_eq!(data[0], imu::REPORT_STREAM_STATUS);
        assert_eq!(on, data[1] == 1);
    }
});
