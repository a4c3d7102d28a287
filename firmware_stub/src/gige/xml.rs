//! The emulated camera's own GenICam XML (GenICam Standard, GenApi schema 1.1), served through the first
//! URL register as `Local:harvester-gige.xml;<address>;<length>` (GigE Vision 2.x, 28.x "Manifest and
//! first URL").
//!
//! Every feature is a thin node over one 32-bit big-endian register of [`super::bootstrap::feat`], so the
//! device logic stays in the register map and the XML only names and bounds it.

use super::bootstrap::feat;
use super::pattern::Format;
use drivers::camera::gige::gvcp::reg;

/// The file name in the first URL.
pub const FILE_NAME: &str = "harvester-gige.xml";

fn int_reg(name: &str, address: u32, access: &str) -> String {
    format!(
        "<IntReg Name=\"{name}\"><Address>0x{address:x}</Address><Length>4</Length>\
         <AccessMode>{access}</AccessMode><pPort>Device</pPort><Sign>Unsigned</Sign>\
         <Endianess>BigEndian</Endianess></IntReg>\n"
    )
}

fn float_reg(name: &str, address: u32) -> String {
    format!(
        "<FloatReg Name=\"{name}\"><Address>0x{address:x}</Address><Length>4</Length>\
         <AccessMode>RW</AccessMode><pPort>Device</pPort><Endianess>BigEndian</Endianess></FloatReg>\n"
    )
}

fn integer(name: &str, value: &str, min: &str, max: &str, access: &str) -> String {
    format!(
        "<Integer Name=\"{name}\"><AccessMode>{access}</AccessMode><pValue>{value}</pValue>\
         {min}{max}</Integer>\n"
    )
}

fn float(name: &str, value: &str, min: f64, max: f64, unit: &str) -> String {
    format!(
        "<Float Name=\"{name}\"><pValue>{value}</pValue><Min>{min}</Min><Max>{max}</Max>\
         <Unit>{unit}</Unit></Float>\n"
    )
}

fn enumeration(name: &str, value: &str, entries: &[(&str, u32)]) -> String {
    let mut s = format!("<Enumeration Name=\"{name}\">");
    for (e, v) in entries {
        s.push_str(&format!(
            "<EnumEntry Name=\"{e}\"><Value>{v}</Value></EnumEntry>"
        ));
    }
    s.push_str(&format!("<pValue>{value}</pValue></Enumeration>\n"));
    s
}

fn command(name: &str, value: &str) -> String {
    format!(
        "<Command Name=\"{name}\"><AccessMode>WO</AccessMode><pValue>{value}</pValue>\
         <CommandValue>1</CommandValue></Command>\n"
    )
}

const FEATURES: [&str; 21] = [
    "Width",
    "Height",
    "OffsetX",
    "OffsetY",
    "SensorWidth",
    "SensorHeight",
    "PixelFormat",
    "PayloadSize",
    "AcquisitionMode",
    "AcquisitionStart",
    "AcquisitionStop",
    "AcquisitionFrameRate",
    "TriggerSelector",
    "TriggerMode",
    "TriggerSource",
    "TriggerSoftware",
    "ExposureTime",
    "Gain",
    "GevSCPSPacketSize",
    "TLParamsLocked",
    "GevGVSPExtendedIDMode",
];

/// The XML text for a sensor of `sensor_w` x `sensor_h` pixels.
pub fn document(model: &str, sensor_w: u32, sensor_h: u32) -> String {
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n");
    s.push_str(&format!(
        "<RegisterDescription ModelName=\"{model}\" VendorName=\"Harvester\" \
         ToolTip=\"Emulated GigE Vision camera\" StandardNameSpace=\"GEV\" SchemaMajorVersion=\"1\" \
         SchemaMinorVersion=\"1\" SchemaSubMinorVersion=\"0\" MajorVersion=\"1\" MinorVersion=\"0\" \
         SubMinorVersion=\"0\" ProductGuid=\"6f1c4d2e-1a2b-4c3d-8e9f-0a1b2c3d4e5f\" \
         VersionGuid=\"0e4f9a7b-5c6d-4e8f-9a0b-1c2d3e4f5a6b\" \
         xmlns=\"http://www.genicam.org/GenApi/Version_1_1\">\n"
    ));
    s.push_str("<Category Name=\"Root\">");
    for f in FEATURES {
        s.push_str(&format!("<pFeature>{f}</pFeature>"));
    }
    s.push_str("</Category>\n");
    let max_w = "<pMax>SensorWidth</pMax>";
    let max_h = "<pMax>SensorHeight</pMax>";
    s.push_str(&integer("Width", "WidthReg", "<Min>1</Min>", max_w, "RW"));
    s.push_str(&integer("Height", "HeightReg", "<Min>1</Min>", max_h, "RW"));
    s.push_str(&integer(
        "OffsetX",
        "OffsetXReg",
        "<Min>0</Min>",
        max_w,
        "RW",
    ));
    s.push_str(&integer(
        "OffsetY",
        "OffsetYReg",
        "<Min>0</Min>",
        max_h,
        "RW",
    ));
    s.push_str(&integer(
        "SensorWidth",
        "SensorWidthReg",
        &format!("<Min>{sensor_w}</Min>"),
        &format!("<Max>{sensor_w}</Max>"),
        "RO",
    ));
    s.push_str(&integer(
        "SensorHeight",
        "SensorHeightReg",
        &format!("<Min>{sensor_h}</Min>"),
        &format!("<Max>{sensor_h}</Max>"),
        "RO",
    ));
    s.push_str(&integer("PayloadSize", "PayloadSizeReg", "", "", "RO"));
    s.push_str(&integer(
        "GevSCPSPacketSize",
        "GevSCPSPacketSizeReg",
        "<Min>576</Min>",
        "<Max>9000</Max>",
        "RW",
    ));
    s.push_str(&integer(
        "TLParamsLocked",
        "TLParamsLockedReg",
        "<Min>0</Min>",
        "<Max>1</Max>",
        "RW",
    ));
    let formats: Vec<(&str, u32)> = Format::ALL.iter().map(|f| (f.name(), f.pfnc())).collect();
    s.push_str(&enumeration("PixelFormat", "PixelFormatReg", &formats));
    s.push_str(&enumeration(
        "AcquisitionMode",
        "AcquisitionModeReg",
        &[("Continuous", 0), ("SingleFrame", 1)],
    ));
    s.push_str(&enumeration(
        "TriggerSelector",
        "TriggerSelectorReg",
        &[("FrameStart", 0)],
    ));
    s.push_str(&enumeration(
        "TriggerMode",
        "TriggerModeReg",
        &[("Off", 0), ("On", 1)],
    ));
    s.push_str(&enumeration(
        "TriggerSource",
        "TriggerSourceReg",
        &[("Software", 0)],
    ));
    s.push_str(&enumeration(
        "GevGVSPExtendedIDMode",
        "GevGVSPExtendedIDModeReg",
        &[("Off", 0), ("On", 1)],
    ));
    // GVSP Configuration bit 1 (MSB-0), spec 28.x.
    s.push_str(&format!(
        "<MaskedIntReg Name=\"GevGVSPExtendedIDModeReg\"><Address>0x{:x}</Address><Length>4</Length>\
         <AccessMode>RW</AccessMode><pPort>Device</pPort><Bit>1</Bit><Sign>Unsigned</Sign>\
         <Endianess>BigEndian</Endianess></MaskedIntReg>\n",
        reg::GVSP_CONFIG
    ));
    s.push_str(&command("AcquisitionStart", "AcquisitionStartReg"));
    s.push_str(&command("AcquisitionStop", "AcquisitionStopReg"));
    s.push_str(&command("TriggerSoftware", "TriggerSoftwareReg"));
    s.push_str(&float(
        "ExposureTime",
        "ExposureTimeReg",
        10.0,
        1_000_000.0,
        "us",
    ));
    s.push_str(&float("Gain", "GainReg", 0.0, 24.0, "dB"));
    s.push_str(&float(
        "AcquisitionFrameRate",
        "AcquisitionFrameRateReg",
        0.1,
        1000.0,
        "Hz",
    ));
    for (name, address, access) in [
        ("WidthReg", feat::WIDTH, "RW"),
        ("HeightReg", feat::HEIGHT, "RW"),
        ("OffsetXReg", feat::OFFSET_X, "RW"),
        ("OffsetYReg", feat::OFFSET_Y, "RW"),
        ("SensorWidthReg", feat::SENSOR_WIDTH, "RO"),
        ("SensorHeightReg", feat::SENSOR_HEIGHT, "RO"),
        ("PixelFormatReg", feat::PIXEL_FORMAT, "RW"),
        ("PayloadSizeReg", feat::PAYLOAD_SIZE, "RO"),
        ("AcquisitionModeReg", feat::ACQUISITION_MODE, "RW"),
        ("AcquisitionStartReg", feat::ACQUISITION_START, "WO"),
        ("AcquisitionStopReg", feat::ACQUISITION_STOP, "WO"),
        ("TriggerSelectorReg", feat::TRIGGER_SELECTOR, "RW"),
        ("TriggerModeReg", feat::TRIGGER_MODE, "RW"),
        ("TriggerSourceReg", feat::TRIGGER_SOURCE, "RW"),
        ("TriggerSoftwareReg", feat::TRIGGER_SOFTWARE, "WO"),
        ("TLParamsLockedReg", feat::TL_PARAMS_LOCKED, "RW"),
        ("GevSCPSPacketSizeReg", reg::SCP0_PACKET_SIZE, "RW"),
    ] {
        s.push_str(&int_reg(name, address, access));
    }
    s.push_str(&float_reg("ExposureTimeReg", feat::EXPOSURE_TIME));
    s.push_str(&float_reg("GainReg", feat::GAIN));
    s.push_str(&float_reg("AcquisitionFrameRateReg", feat::FRAME_RATE));
    s.push_str("<Port Name=\"Device\"/>\n</RegisterDescription>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn our_client_parses_it() {
        let nodes = drivers::camera::gige::genicam::NodeMap::parse(&document("M", 640, 480))
            .expect("our own XML parses");
        for f in FEATURES {
            assert!(nodes.has(f), "{f}");
        }
    }
}
