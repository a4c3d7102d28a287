//! The ZED 2 / 2i video modes: four per-eye resolutions, each at the frame rates the camera's UVC
//! descriptors offer (Stereolabs' published table; `zed-open-capture`'s `RESOLUTION` enum), the
//! frame being both eyes side by side (left eye in the left half) in YUYV 4:2:2.

use crate::camera::files::ZedResolution;

/// The frame rates the camera offers at `res`, highest first.
pub fn frame_rates(res: ZedResolution) -> &'static [u32] {
    match res {
        ZedResolution::TwoK => &[15],
        ZedResolution::Fhd => &[30, 15],
        ZedResolution::Hd => &[60, 30, 15],
        ZedResolution::Vga => &[100, 60, 30, 15],
    }
}

/// One mode: a per-eye resolution and a frame rate the camera offers at it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mode {
    pub resolution: ZedResolution,
    pub fps: u32,
}

impl Mode {
    /// Every mode, largest resolution and highest rate first.
    pub fn all() -> impl Iterator<Item = Mode> {
        ZedResolution::ALL.into_iter().flat_map(|resolution| {
            frame_rates(resolution)
                .iter()
                .map(move |&fps| Mode { resolution, fps })
        })
    }

    /// The V4L2 frame size (both eyes side by side).
    pub fn frame_size(self) -> (u32, u32) {
        let (w, h) = self.resolution.size();
        (2 * w, h)
    }

    /// The name in `mode = "hd720@30"`: `hd2k`, `hd1080`, `hd720` or `vga`, `@`, the rate.
    pub fn name(self) -> String {
        format!("{}@{}", res_name(self.resolution), self.fps)
    }
}

fn res_name(r: ZedResolution) -> &'static str {
    match r {
        ZedResolution::TwoK => "hd2k",
        ZedResolution::Fhd => "hd1080",
        ZedResolution::Hd => "hd720",
        ZedResolution::Vga => "vga",
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    /// `hd720@30`; a mode the camera lacks is refused with the rates it has at that resolution.
    fn from_str(s: &str) -> Result<Self, String> {
        let all = || Mode::all().map(|m| m.name()).collect::<Vec<_>>().join(", ");
        let (r, f) = s
            .split_once('@')
            .ok_or_else(|| format!("ZED mode {s:?}: expected RESOLUTION@FPS, one of {}", all()))?;
        let resolution = ZedResolution::ALL
            .into_iter()
            .find(|&x| res_name(x).eq_ignore_ascii_case(r))
            .ok_or_else(|| {
                format!("ZED mode {s:?}: unknown resolution {r:?} (hd2k, hd1080, hd720, vga)")
            })?;
        let fps: u32 = f
            .parse()
            .map_err(|_| format!("ZED mode {s:?}: frame rate {f:?} is not a whole number"))?;
        if !frame_rates(resolution).contains(&fps) {
            return Err(format!(
                "ZED mode {s:?}: the camera has no {fps} fps at {r} (it has {:?})",
                frame_rates(resolution)
            ));
        }
        Ok(Mode { resolution, fps })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_parse_and_print_and_missing_ones_are_refused() {
        assert_eq!(Mode::all().count(), 10);
        for m in Mode::all() {
            assert_eq!(m.name().parse::<Mode>(), Ok(m));
        }
        let hd60: Mode = "HD720@60".parse().unwrap();
        assert_eq!(hd60.frame_size(), (2560, 720));
        let e = "hd1080@60".parse::<Mode>().unwrap_err();
        assert!(e.contains("no 60 fps") && e.contains("[30, 15]"), "{e}");
        assert!(
            "hd720"
                .parse::<Mode>()
                .unwrap_err()
                .contains("RESOLUTION@FPS")
        );
        assert!(
            "4k@15"
                .parse::<Mode>()
                .unwrap_err()
                .contains("unknown resolution")
        );
        assert!(
            "vga@x"
                .parse::<Mode>()
                .unwrap_err()
                .contains("not a whole number")
        );
    }
}
