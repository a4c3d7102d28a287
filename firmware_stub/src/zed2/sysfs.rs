//! The emulated camera's sysfs entries, laid out as Linux lays out a ZED 2 on a USB 3 port: the
//! camera's internal hub, the video function (`idVendor` 2b03, `idProduct` f780 for a ZED 2, f880
//! for a 2i) with its UVC interface and `video4linux/videoN`, and the sensor MCU (f781 / f881)
//! with its HID interface and `hidraw/hidrawN`; `class/video4linux` and `class/hidraw` link to them
//! (the kernel's sysfs ABI: Documentation/ABI/stable/sysfs-bus-usb, sysfs-class-video4linux is
//! testing/), and `dev/char/MAJOR:MINOR` links to each node's entry, whose `uevent` names it. Placeholders
//! of the nodes go in `dev/`: the shim answers their calls.

use super::device::Product;
use anyhow::Context;
use drivers::camera::zed2::discovery::{MCU_ZED2, MCU_ZED2I, VENDOR, VIDEO_ZED2, VIDEO_ZED2I};
use std::path::{Path, PathBuf};

pub struct Nodes {
    pub video: PathBuf,
    pub hidraw: PathBuf,
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, format!("{text}\n")).with_context(|| path.display().to_string())
}

fn link(target: &Path, at: &Path) -> anyhow::Result<()> {
    let _ = std::fs::remove_file(at);
    std::os::unix::fs::symlink(target, at).with_context(|| at.display().to_string())
}

pub fn write_tree(
    root: &Path,
    product: Product,
    serial: u32,
    firmware: &str,
) -> anyhow::Result<Nodes> {
    let sys = root.join("sys");
    let (video_id, mcu_id) = match product {
        Product::Zed2 => (VIDEO_ZED2, MCU_ZED2),
        Product::Zed2i => (VIDEO_ZED2I, MCU_ZED2I),
    };
    let hub_rel = "devices/pci0000:00/0000:00:14.0/usb2/2-1";
    let hub = sys.join(hub_rel);
    let usb_device = |dir: &Path, id: u16, name: &str| -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
        write(&dir.join("idVendor"), &format!("{VENDOR:04x}"))?;
        write(&dir.join("idProduct"), &format!("{id:04x}"))?;
        write(&dir.join("bcdDevice"), firmware)?;
        write(&dir.join("manufacturer"), "Stereolabs")?;
        write(&dir.join("product"), name)?;
        write(&dir.join("serial"), &serial.to_string())?;
        Ok(())
    };
    let camera = hub.join("2-1.1");
    usb_device(&camera, video_id, product.name())?;
    let video_rel = "2-1.1/2-1.1:1.0/video4linux/video0";
    let video_dir = hub.join(video_rel);
    std::fs::create_dir_all(&video_dir)?;
    write(
        &video_dir.join("name"),
        &format!("{}: {}", product.name(), product.name()),
    )?;
    write(&video_dir.join("dev"), "81:0")?;
    write(&video_dir.join("index"), "0")?;
    write(
        &video_dir.join("uevent"),
        "MAJOR=81\nMINOR=0\nDEVNAME=video0",
    )?;
    let mcu = hub.join("2-1.2");
    usb_device(&mcu, mcu_id, &format!("{} HID INTERFACE", product.name()))?;
    let hid_rel = format!("2-1.2/2-1.2:1.0/0003:{VENDOR:04X}:{mcu_id:04X}.0001/hidraw/hidraw0");
    let hid_dir = hub.join(&hid_rel);
    std::fs::create_dir_all(&hid_dir)?;
    write(&hid_dir.join("dev"), "243:0")?;
    write(
        &hid_dir.join("uevent"),
        "MAJOR=243\nMINOR=0\nDEVNAME=hidraw0",
    )?;
    for (class, name, number, rel) in [
        ("video4linux", "video0", "81:0", video_rel.to_string()),
        ("hidraw", "hidraw0", "243:0", hid_rel),
    ] {
        let target = Path::new("../..").join(hub_rel).join(rel);
        for (dir, entry) in [
            (sys.join("class").join(class), name),
            (sys.join("dev/char"), number),
        ] {
            std::fs::create_dir_all(&dir)?;
            link(&target, &dir.join(entry))?;
        }
    }
    let dev = root.join("dev");
    std::fs::create_dir_all(&dev)?;
    let nodes = Nodes {
        video: dev.join("video0"),
        hidraw: dev.join("hidraw0"),
    };
    for p in [&nodes.video, &nodes.hidraw] {
        std::fs::write(p, b"").with_context(|| p.display().to_string())?;
    }
    Ok(nodes)
}
