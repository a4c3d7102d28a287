//! Pixel formats the emulated camera streams (GenICam PFNC values) and its test pattern.

/// A pixel format the emulated camera can stream: 8 bits a channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Mono8,
    BayerRG8,
    BayerGR8,
    BayerGB8,
    BayerBG8,
    Rgb8,
}

impl Format {
    /// Every format, in the PixelFormat enumeration's order.
    pub const ALL: [Format; 6] = [
        Format::Mono8,
        Format::BayerRG8,
        Format::BayerGR8,
        Format::BayerGB8,
        Format::BayerBG8,
        Format::Rgb8,
    ];

    /// The PFNC name (also the `--pixel-format` spelling).
    pub fn name(self) -> &'static str {
        match self {
            Format::Mono8 => "Mono8",
            Format::BayerRG8 => "BayerRG8",
            Format::BayerGR8 => "BayerGR8",
            Format::BayerGB8 => "BayerGB8",
            Format::BayerBG8 => "BayerBG8",
            Format::Rgb8 => "RGB8",
        }
    }

    /// The PFNC value (PFNC 2.x).
    pub fn pfnc(self) -> u32 {
        match self {
            Format::Mono8 => 0x0108_0001,
            Format::BayerGR8 => 0x0108_0008,
            Format::BayerRG8 => 0x0108_0009,
            Format::BayerGB8 => 0x0108_000A,
            Format::BayerBG8 => 0x0108_000B,
            Format::Rgb8 => 0x0218_0014,
        }
    }

    /// The format of a PFNC value, if the camera streams it.
    pub fn from_pfnc(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.pfnc() == v)
    }

    /// Bytes a pixel.
    pub fn bytes_per_pixel(self) -> usize {
        if self == Format::Rgb8 { 3 } else { 1 }
    }
}

impl std::str::FromStr for Format {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|f| f.name()).collect();
                format!("pixel format {s:?}: one of {}", names.join(", "))
            })
    }
}

/// The test pattern: a diagonal ramp moving one step a frame, byte `(x + y + frame + 85 c) mod 256` for
/// channel `c` of pixel `(x, y)`. `out` is resized to the frame.
pub fn render(out: &mut Vec<u8>, format: Format, width: usize, height: usize, frame: u64) {
    let bpp = format.bytes_per_pixel();
    out.resize(width * height * bpp, 0);
    let k = frame as usize;
    for (y, row) in out.chunks_exact_mut(width * bpp).enumerate() {
        for (x, px) in row.chunks_exact_mut(bpp).enumerate() {
            for (c, b) in px.iter_mut().enumerate() {
                *b = ((x + y + k + 85 * c) & 0xFF) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_values_round_trip() {
        for f in Format::ALL {
            assert_eq!(f.name().parse::<Format>().unwrap(), f);
            assert_eq!(Format::from_pfnc(f.pfnc()), Some(f));
        }
        assert!("Mono16".parse::<Format>().is_err());
    }

    #[test]
    fn pattern_is_the_ramp() {
        let mut v = Vec::new();
        render(&mut v, Format::Rgb8, 4, 2, 3);
        assert_eq!(v.len(), 24);
        assert_eq!(&v[..3], &[3, 88, 173]);
        assert_eq!(v[3 * 5], 3 + 1 + 1);
    }
}
