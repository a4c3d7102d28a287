//! Where the GenICam XML lives (GigE Vision 2.x, 28.x "Manifest"/"First URL"; GenICam GenTL URL syntax):
//! `Local:name.xml;address;length` (hex address and length) in the device's memory, optionally zipped.
//! Zipped files are read with our own reader of the one entry a camera stores (PKWARE APPNOTE 4.3.7,
//! stored or deflated), inflated by `miniz_oxide` with a size limit.

use super::super::{GigeError, Result};

/// The largest XML we accept, zipped or not (real cameras ship a few hundred kB).
pub const MAX_XML_BYTES: usize = 16 << 20;

/// A parsed `Local:` URL.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LocalUrl {
    pub file: String,
    pub address: u64,
    pub length: usize,
}

impl LocalUrl {
    /// Parses the first URL register's text (NUL-terminated in its 512 bytes).
    pub fn parse(raw: &str) -> Result<Self> {
        let text = raw.trim_end_matches('\0').trim();
        let bad = |why: &str| GigeError::GenIcam(format!("URL {text:?}: {why}"));
        let lower = text.to_ascii_lowercase();
        let rest = if lower.starts_with("local:") {
            &text[6..]
        } else {
            return Err(bad("only Local: URLs are supported (not file: or http:)"));
        };
        let mut parts = rest.split(';');
        let file = parts
            .next()
            .unwrap_or("")
            .trim_start_matches("///")
            .to_string();
        let hex = |s: Option<&str>| {
            let s = s.ok_or_else(|| bad("expected name;address;length"))?.trim();
            let s = s.trim_start_matches("0x").trim_start_matches("0X");
            u64::from_str_radix(s, 16).map_err(|_| bad("address and length must be hex"))
        };
        let address = hex(parts.next())?;
        let length = hex(parts.next())?;
        if length == 0
            || length > MAX_XML_BYTES as u64
            || address
                .checked_add(length)
                .is_none_or(|e| e > u64::from(u32::MAX) + 1)
        {
            return Err(bad("length out of range"));
        }
        Ok(Self {
            file,
            address,
            length: length as usize,
        })
    }

    /// Whether the file is a zip archive (by its name, as the URL syntax says).
    pub fn is_zip(&self) -> bool {
        self.file.to_ascii_lowercase().ends_with(".zip")
    }
}

/// The XML text of a fetched file: unzipped if needed, UTF-8 checked.
pub fn xml_text(url: &LocalUrl, data: &[u8]) -> Result<String> {
    let bytes = if url.is_zip() {
        unzip_first(data)?
    } else {
        data.to_vec()
    };
    let mut text = String::from_utf8(bytes)
        .map_err(|e| GigeError::GenIcam(format!("XML is not UTF-8: {e}")))?;
    // Some cameras pad the file with NULs up to its register length.
    let end = text.trim_end_matches('\0').len();
    text.truncate(end);
    Ok(text)
}

/// The first entry of a zip archive, via its local file header (APPNOTE 4.3.7).
pub fn unzip_first(data: &[u8]) -> Result<Vec<u8>> {
    let bad = |why: &str| GigeError::GenIcam(format!("zipped XML: {why}"));
    if data.len() < 30 || data[..4] != [0x50, 0x4B, 0x03, 0x04] {
        return Err(bad("no local file header"));
    }
    let le16 = |at: usize| u16::from_le_bytes([data[at], data[at + 1]]) as usize;
    let le32 = |at: usize| {
        u32::from_le_bytes([data[at], data[at + 1], data[at + 2], data[at + 3]]) as usize
    };
    let flags = le16(6);
    let method = le16(8);
    let name_len = le16(26);
    let extra_len = le16(28);
    let start = 30 + name_len + extra_len;
    let mut size = le32(18);
    if flags & 0x08 != 0 || size == 0 {
        // Sizes in a data descriptor: take everything up to the end and let inflate find the end.
        size = data.len().saturating_sub(start);
    }
    let body = data
        .get(start..start.saturating_add(size).min(data.len()))
        .ok_or_else(|| bad("truncated"))?;
    match method {
        0 => Ok(body.to_vec()),
        8 => miniz_oxide::inflate::decompress_to_vec_with_limit(body, MAX_XML_BYTES)
            .map_err(|e| bad(&format!("inflate failed: {e:?}"))),
        m => Err(bad(&format!("compression method {m} not supported"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_local_urls() {
        let u = LocalUrl::parse("Local:arv-fake-camera.xml;10000;3e68\0\0").unwrap();
        assert_eq!((u.address, u.length, u.is_zip()), (0x10000, 0x3e68, false));
        assert!(LocalUrl::parse("Local:x.zip;0x8000;0x10").unwrap().is_zip());
        assert!(LocalUrl::parse("http://example/x.xml").is_err());
        assert!(LocalUrl::parse("Local:x.xml;zz;10").is_err());
        assert!(LocalUrl::parse("Local:x.xml;ffffffff;ffffff").is_err());
    }

    #[test]
    fn stored_and_deflated_zip_entries() {
        let xml = b"<RegisterDescription/>";
        let mut z = vec![0x50, 0x4B, 0x03, 0x04, 20, 0, 0, 0, 8, 0];
        let deflated = miniz_oxide::deflate::compress_to_vec(xml, 6);
        z.extend_from_slice(&[0; 8]); // time, date, crc
        z.extend_from_slice(&(deflated.len() as u32).to_le_bytes());
        z.extend_from_slice(&(xml.len() as u32).to_le_bytes());
        z.extend_from_slice(&1u16.to_le_bytes());
        z.extend_from_slice(&0u16.to_le_bytes());
        z.push(b'a');
        z.extend_from_slice(&deflated);
        assert_eq!(unzip_first(&z).unwrap(), xml);
        assert!(unzip_first(&z[..20]).is_err());
    }
}
