//! The camera settings a ZED 2 exposes as V4L2 controls (the UVC processing unit's, V4L2 UAPI "User
//! Controls"), by name, with the range checked against what the camera itself reports
//! (VIDIOC_QUERY_EXT_CTRL) before anything is sent: a value out of range is refused with the range
//! in the error, where the kernel would silently clamp it.

use v4l::v4l_sys as sys;

/// One setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Setting {
    Brightness,
    Contrast,
    Saturation,
    Hue,
    Sharpness,
    Gamma,
    Exposure,
    Gain,
    /// The automatic exposure and gain (the ZED's AEC/AGC is one switch): 0 or 1.
    AutoExposureGain,
    /// White balance temperature, kelvin.
    WhiteBalance,
    AutoWhiteBalance,
}

impl Setting {
    pub const ALL: [Setting; 11] = [
        Setting::Brightness,
        Setting::Contrast,
        Setting::Saturation,
        Setting::Hue,
        Setting::Sharpness,
        Setting::Gamma,
        Setting::Exposure,
        Setting::Gain,
        Setting::AutoExposureGain,
        Setting::WhiteBalance,
        Setting::AutoWhiteBalance,
    ];

    /// The V4L2 control id.
    pub fn id(self) -> u32 {
        match self {
            Setting::Brightness => sys::V4L2_CID_BRIGHTNESS,
            Setting::Contrast => sys::V4L2_CID_CONTRAST,
            Setting::Saturation => sys::V4L2_CID_SATURATION,
            Setting::Hue => sys::V4L2_CID_HUE,
            Setting::Sharpness => sys::V4L2_CID_SHARPNESS,
            Setting::Gamma => sys::V4L2_CID_GAMMA,
            Setting::Exposure => sys::V4L2_CID_EXPOSURE,
            Setting::Gain => sys::V4L2_CID_GAIN,
            Setting::AutoExposureGain => sys::V4L2_CID_AUTOGAIN,
            Setting::WhiteBalance => sys::V4L2_CID_WHITE_BALANCE_TEMPERATURE,
            Setting::AutoWhiteBalance => sys::V4L2_CID_AUTO_WHITE_BALANCE,
        }
    }

    /// The name on the command line and in errors.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Brightness => "brightness",
            Setting::Contrast => "contrast",
            Setting::Saturation => "saturation",
            Setting::Hue => "hue",
            Setting::Sharpness => "sharpness",
            Setting::Gamma => "gamma",
            Setting::Exposure => "exposure",
            Setting::Gain => "gain",
            Setting::AutoExposureGain => "auto-exposure-gain",
            Setting::WhiteBalance => "white-balance",
            Setting::AutoWhiteBalance => "auto-white-balance",
        }
    }
}

impl std::str::FromStr for Setting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Setting::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Setting::ALL.iter().map(|c| c.name()).collect();
                format!("unknown ZED setting {s:?} (one of {})", names.join(", "))
            })
    }
}

/// A control's range as the camera reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Range {
    pub min: i64,
    pub max: i64,
    pub step: u64,
    pub default: i64,
}

impl Range {
    /// `value` if the camera takes it, else an error naming the setting and the range.
    pub fn check(&self, setting: Setting, value: i64) -> Result<i64, String> {
        let on_step = self.step <= 1 || (value - self.min) % self.step as i64 == 0;
        if value < self.min || value > self.max || !on_step {
            return Err(format!(
                "{} {value} is out of range: the camera takes {}..={} in steps of {}",
                setting.name(),
                self.min,
                self.max,
                self.step
            ));
        }
        Ok(value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_outside_the_range_or_off_the_step_are_refused_with_the_range() {
        let wb = Range {
            min: 2800,
            max: 6500,
            step: 100,
            default: 4600,
        };
        assert_eq!(wb.check(Setting::WhiteBalance, 5000), Ok(5000));
        let e = wb.check(Setting::WhiteBalance, 7000).unwrap_err();
        assert!(
            e.contains("white-balance 7000") && e.contains("2800..=6500 in steps of 100"),
            "{e}"
        );
        assert!(wb.check(Setting::WhiteBalance, 5050).is_err());
        assert!(wb.check(Setting::WhiteBalance, 2700).is_err());
        assert_eq!("gain".parse::<Setting>(), Ok(Setting::Gain));
        assert!(
            "iso"
                .parse::<Setting>()
                .unwrap_err()
                .contains("auto-exposure-gain")
        );
    }
}
