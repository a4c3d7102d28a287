//! The emulated ZED 2's V4L2 controls: the UVC processing-unit controls a ZED 2 exposes, with the
//! ranges of the ZED SDK's `VIDEO_SETTINGS` (brightness, contrast, saturation, sharpness 0-8, hue
//! 0-11, gamma 1-9, gain and exposure 0-100, white balance 2800-6500 K in steps of 100), all in the
//! user control class (V4L2 UAPI, "User Controls").
//!
//! As the kernel's control framework does for integer controls (`v4l2-ctrls-core.c`, std_validate),
//! a value outside the range is clamped to it and rounded to the step; a control that does not exist
//! is EINVAL. Writing exposure or gain switches the automatic exposure and gain off, as the
//! camera's firmware does (its AEC/AGC is one switch, V4L2_CID_AUTOGAIN here).

use v4l::v4l_sys as sys;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Integer,
    Boolean,
    /// The class control (V4L2_CTRL_TYPE_CTRL_CLASS): names the class, holds no value.
    Class,
}

#[derive(Clone, Copy, Debug)]
pub struct Desc {
    pub id: u32,
    pub name: &'static str,
    pub kind: Kind,
    pub min: i32,
    pub max: i32,
    pub step: i32,
    pub default: i32,
}

const fn int(id: u32, name: &'static str, min: i32, max: i32, step: i32, default: i32) -> Desc {
    Desc {
        id,
        name,
        kind: Kind::Integer,
        min,
        max,
        step,
        default,
    }
}

const fn boolean(id: u32, name: &'static str, default: i32) -> Desc {
    Desc {
        id,
        name,
        kind: Kind::Boolean,
        min: 0,
        max: 1,
        step: 1,
        default,
    }
}

/// Every control, in id order (VIDIOC_QUERYCTRL's V4L2_CTRL_FLAG_NEXT_CTRL walks it).
pub const DESCS: [Desc; 12] = [
    Desc {
        id: sys::V4L2_CID_USER_CLASS,
        name: "User Controls",
        kind: Kind::Class,
        min: 0,
        max: 0,
        step: 0,
        default: 0,
    },
    int(sys::V4L2_CID_BRIGHTNESS, "Brightness", 0, 8, 1, 4),
    int(sys::V4L2_CID_CONTRAST, "Contrast", 0, 8, 1, 4),
    int(sys::V4L2_CID_SATURATION, "Saturation", 0, 8, 1, 4),
    int(sys::V4L2_CID_HUE, "Hue", 0, 11, 1, 0),
    boolean(
        sys::V4L2_CID_AUTO_WHITE_BALANCE,
        "White Balance, Automatic",
        1,
    ),
    int(sys::V4L2_CID_GAMMA, "Gamma", 1, 9, 1, 8),
    int(sys::V4L2_CID_EXPOSURE, "Exposure", 0, 100, 1, 50),
    boolean(sys::V4L2_CID_AUTOGAIN, "Gain, Automatic", 1),
    int(sys::V4L2_CID_GAIN, "Gain", 0, 100, 1, 50),
    int(
        sys::V4L2_CID_WHITE_BALANCE_TEMPERATURE,
        "White Balance Temperature",
        2800,
        6500,
        100,
        4600,
    ),
    int(sys::V4L2_CID_SHARPNESS, "Sharpness", 0, 8, 1, 4),
];

pub fn desc(id: u32) -> Option<&'static Desc> {
    DESCS.iter().find(|d| d.id == id)
}

/// The first control after `id` (V4L2_CTRL_FLAG_NEXT_CTRL).
pub fn next_after(id: u32) -> Option<&'static Desc> {
    DESCS.iter().find(|d| d.id > id)
}

/// The current values, and a counter that changes with every change (the frame cache's key).
#[derive(Clone, Debug)]
pub struct Controls {
    values: [i32; DESCS.len()],
    pub version: u64,
}

impl Default for Controls {
    fn default() -> Self {
        Self {
            values: DESCS.map(|d| d.default),
            version: 0,
        }
    }
}

impl Controls {
    pub fn get(&self, id: u32) -> Option<i32> {
        let i = DESCS
            .iter()
            .position(|d| d.id == id && d.kind != Kind::Class)?;
        Some(self.values[i])
    }

    /// `value` clamped to the control's range and rounded to its step, as the kernel stores it.
    pub fn validate(id: u32, value: i64) -> Option<i32> {
        let d = desc(id).filter(|d| d.kind != Kind::Class)?;
        let v = value.clamp(i64::from(d.min), i64::from(d.max));
        let step = i64::from(d.step.max(1));
        let v = i64::from(d.min) + (v - i64::from(d.min) + step / 2) / step * step;
        Some(v.min(i64::from(d.max)) as i32)
    }

    /// Sets `id` to `value` (already validated); returns the controls whose value changed.
    pub fn set(&mut self, id: u32, value: i32) -> Vec<u32> {
        let mut changed = Vec::new();
        let Some(i) = DESCS.iter().position(|d| d.id == id) else {
            return changed;
        };
        if self.values[i] != value {
            self.values[i] = value;
            self.version += 1;
            changed.push(id);
        }
        if id == sys::V4L2_CID_EXPOSURE || id == sys::V4L2_CID_GAIN {
            changed.extend(self.set(sys::V4L2_CID_AUTOGAIN, 0));
        }
        changed
    }

    fn value(&self, id: u32) -> i32 {
        self.get(id).unwrap_or(0)
    }

    /// What the controls do to the image: the exposure factor (1 at automatic exposure and gain, or
    /// at the default exposure and gain), the red and blue white-balance gains, the brightness
    /// offset, the contrast and saturation factors and the gamma exponent.
    pub fn look(&self) -> Look {
        let exposure = if self.value(sys::V4L2_CID_AUTOGAIN) != 0 {
            1.0
        } else {
            let e = f64::from(self.value(sys::V4L2_CID_EXPOSURE)) / 50.0;
            let g = (1.0 + f64::from(self.value(sys::V4L2_CID_GAIN)) / 100.0) / 1.5;
            e * g
        };
        let (red, blue) = if self.value(sys::V4L2_CID_AUTO_WHITE_BALANCE) != 0 {
            (1.0, 1.0)
        } else {
            let t = f64::from(self.value(sys::V4L2_CID_WHITE_BALANCE_TEMPERATURE)) / 4600.0;
            (t, 1.0 / t)
        };
        Look {
            exposure,
            red,
            blue,
            brightness: (f64::from(self.value(sys::V4L2_CID_BRIGHTNESS)) - 4.0) * 8.0,
            contrast: f64::from(self.value(sys::V4L2_CID_CONTRAST)) / 4.0,
            saturation: f64::from(self.value(sys::V4L2_CID_SATURATION)) / 4.0,
            gamma: 8.0 / f64::from(self.value(sys::V4L2_CID_GAMMA).max(1)),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Look {
    pub exposure: f64,
    pub red: f64,
    pub blue: f64,
    pub brightness: f64,
    pub contrast: f64,
    pub saturation: f64,
    pub gamma: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_clamped_and_manual_exposure_turns_auto_off() {
        assert_eq!(Controls::validate(sys::V4L2_CID_GAIN, 250), Some(100));
        assert_eq!(Controls::validate(sys::V4L2_CID_GAIN, -3), Some(0));
        assert_eq!(
            Controls::validate(sys::V4L2_CID_WHITE_BALANCE_TEMPERATURE, 4649),
            Some(4600)
        );
        assert_eq!(Controls::validate(sys::V4L2_CID_USER_CLASS, 0), None);
        assert_eq!(Controls::validate(0x0098_0999, 0), None);
        let mut c = Controls::default();
        assert_eq!(c.look().exposure, 1.0);
        c.set(sys::V4L2_CID_EXPOSURE, 100);
        assert_eq!(c.get(sys::V4L2_CID_AUTOGAIN), Some(0));
        assert!((c.look().exposure - 2.0).abs() < 1e-12);
        assert!(DESCS.windows(2).all(|w| w[0].id < w[1].id));
    }
}
