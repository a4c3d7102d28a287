//! Finding ZED 2 / 2i cameras in sysfs: every video node whose USB device has Stereolabs' vendor id
//! and a ZED 2 / 2i video product id, and beside it (behind the camera's own hub) the sensor MCU's
//! hidraw node. The ids are Stereolabs' (`zed-open-capture`, defines.hpp); the layout is the
//! kernel's sysfs ABI (Documentation/ABI/stable/sysfs-bus-usb: idVendor, idProduct, bcdDevice,
//! serial; class/video4linux/videoN and class/hidraw/hidrawN link into the device tree, and a
//! node's USB device is the nearest ancestor with an idVendor).

use std::path::{Path, PathBuf};

pub const VENDOR: u16 = 0x2b03;
pub const VIDEO_ZED2: u16 = 0xf780;
pub const VIDEO_ZED2I: u16 = 0xf880;
pub const MCU_ZED2: u16 = 0xf781;
pub const MCU_ZED2I: u16 = 0xf881;

/// Where sysfs and the device nodes are: `/sys` and `/dev` on a real machine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Roots {
    pub sys: PathBuf,
    pub dev: PathBuf,
}

impl Default for Roots {
    fn default() -> Self {
        Self {
            sys: PathBuf::from("/sys"),
            dev: PathBuf::from("/dev"),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Model {
    Zed2,
    Zed2i,
}

impl Model {
    pub fn name(self) -> &'static str {
        match self {
            Model::Zed2 => "ZED 2",
            Model::Zed2i => "ZED 2i",
        }
    }
}

/// One camera as sysfs shows it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Found {
    pub model: Model,
    /// The video node (`<dev>/videoN`).
    pub video: PathBuf,
    /// The sensor MCU's node (`<dev>/hidrawN`), when it is there.
    pub hidraw: Option<PathBuf>,
    /// The USB device release (bcdDevice), which is the firmware version.
    pub firmware: String,
    /// The USB device's directory in sysfs.
    pub usb_device: PathBuf,
}

fn read(p: &Path) -> Option<String> {
    std::fs::read_to_string(p)
        .ok()
        .map(|s| s.trim().to_string())
}

/// The USB device a class entry belongs to and its (vendor, product).
fn usb_device(entry: &Path) -> Option<(PathBuf, u16, u16)> {
    let real = std::fs::canonicalize(entry).ok()?;
    real.ancestors().find_map(|dir| {
        let vendor = u16::from_str_radix(&read(&dir.join("idVendor"))?, 16).ok()?;
        let product = u16::from_str_radix(&read(&dir.join("idProduct"))?, 16).ok()?;
        Some((dir.to_path_buf(), vendor, product))
    })
}

fn entries(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// Why a node is not a ZED 2, or sysfs could not say.
#[derive(Debug, thiserror::Error)]
pub enum DiscoveryError {
    #[error("{0}: no such video node in {1} (class/video4linux)")]
    NoSuchNode(PathBuf, PathBuf),
    #[error(
        "{node}: not a ZED 2 / 2i: its USB device {usb} is {vendor:04x}:{product:04x}, not 2b03:f780 or 2b03:f880"
    )]
    NotAZed {
        node: PathBuf,
        usb: PathBuf,
        vendor: u16,
        product: u16,
    },
    #[error("{0}: sysfs shows no USB device above it")]
    NotUsb(PathBuf),
}

/// What sysfs says about the video node `name` (`videoN`).
fn examine(roots: &Roots, name: &str) -> Result<Found, DiscoveryError> {
    let entry = roots.sys.join("class/video4linux").join(name);
    let node = roots.dev.join(name);
    if !entry.exists() {
        return Err(DiscoveryError::NoSuchNode(node, roots.sys.clone()));
    }
    let (usb, vendor, product) =
        usb_device(&entry).ok_or_else(|| DiscoveryError::NotUsb(node.clone()))?;
    let model = match (vendor, product) {
        (VENDOR, VIDEO_ZED2) => Model::Zed2,
        (VENDOR, VIDEO_ZED2I) => Model::Zed2i,
        _ => {
            return Err(DiscoveryError::NotAZed {
                node,
                usb,
                vendor,
                product,
            });
        }
    };
    let mcu_id = match model {
        Model::Zed2 => MCU_ZED2,
        Model::Zed2i => MCU_ZED2I,
    };
    let hub = usb.parent().map(Path::to_path_buf);
    let hidraw = entries(&roots.sys.join("class/hidraw"))
        .into_iter()
        .find(|e| {
            usb_device(e).is_some_and(|(d, v, p)| {
                v == VENDOR && p == mcu_id && d.parent().map(Path::to_path_buf) == hub
            })
        })
        .and_then(|e| e.file_name().map(|n| roots.dev.join(n)));
    Ok(Found {
        model,
        video: node,
        hidraw,
        firmware: read(&usb.join("bcdDevice")).unwrap_or_default(),
        usb_device: usb,
    })
}

/// Every ZED 2 / 2i capture node. A camera's metadata node (uvcvideo gives each camera a second
/// node, `index` 1) is left out.
pub fn discover(roots: &Roots) -> Vec<Found> {
    entries(&roots.sys.join("class/video4linux"))
        .into_iter()
        .filter(|e| read(&e.join("index")).is_none_or(|i| i == "0"))
        .filter_map(|e| examine(roots, e.file_name()?.to_str()?).ok())
        .collect()
}

/// The camera behind the video node `node` (`<dev>/videoN`), or why it is not a ZED 2.
pub fn identify(roots: &Roots, node: &Path) -> Result<Found, DiscoveryError> {
    let name = node
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| DiscoveryError::NoSuchNode(node.to_path_buf(), roots.sys.clone()))?;
    examine(roots, name)
}
