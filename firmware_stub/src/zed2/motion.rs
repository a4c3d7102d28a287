//! The scripted motion the emulated MCU's sensors report: what a test compares the driver's samples
//! with. Smooth, bounded signals of the MCU's time (sums of sines of distinct frequencies, so that
//! every axis differs and a swapped axis or a wrong scale shows), in SI units: a camera held with
//! gravity's reaction along its IMU's +y and swayed about all three axes; a steady field of about
//! 45 uT; the barometer, thermometers and hygrometer of a greenhouse. A script, not a simulation:
//! the accelerometer and the gyroscope are not integrated into one another.

use std::f64::consts::TAU;

/// The sensors' readings at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// Specific force, m/s^2.
    pub accel: [f64; 3],
    /// Angular velocity, rad/s.
    pub gyro: [f64; 3],
    /// Magnetic flux density, T.
    pub magnetic: [f64; 3],
    pub imu_temperature_c: f64,
    pub air_temperature_c: f64,
    pub pressure_pa: f64,
    pub humidity_pct: f64,
    /// Left and right image sensors.
    pub sensor_temperatures_c: [f64; 2],
}

fn wave(amplitude: f64, hz: f64, phase: f64, t: f64) -> f64 {
    amplitude * (TAU * hz * t + phase).sin()
}

/// The readings `t` seconds after the MCU started.
pub fn at(t: f64) -> Reading {
    Reading {
        accel: [
            wave(0.8, 0.5, 0.0, t),
            9.80665 + wave(0.4, 1.1, 0.3, t),
            wave(0.6, 0.7, 1.2, t),
        ],
        gyro: [
            wave(0.35, 0.5, 0.5, t),
            wave(0.25, 0.8, 1.0, t),
            wave(0.15, 0.3, 2.0, t),
        ],
        magnetic: [
            20e-6 + wave(3e-6, 0.2, 0.0, t),
            -38e-6 + wave(2e-6, 0.3, 1.0, t),
            9e-6,
        ],
        imu_temperature_c: 31.2 + wave(0.3, 0.05, 0.0, t),
        air_temperature_c: 24.5 + wave(0.5, 0.02, 0.0, t),
        pressure_pa: 101_325.0 + wave(12.0, 0.1, 0.0, t),
        humidity_pct: 62.0 + wave(1.5, 0.04, 0.0, t),
        sensor_temperatures_c: [40.1 + wave(0.2, 0.03, 0.0, t), 40.6],
    }
}
