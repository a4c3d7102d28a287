//! The GenICam loader: the first URL register's text, zipped or plain XML, and the evaluation of every
//! node of the parsed XML against arbitrary register contents.
//!
//! Properties: nothing panics, overflows the stack or hangs (cycles and exponential references are
//! bounded); malformed URLs, archives, XML, formulas and register values are errors.
#![no_main]

use drivers::camera::gige::GigeError;
use drivers::camera::gige::genicam::{NodeMap, Port, url};
use libfuzzer_sys::fuzz_target;

/// Register memory of 4 KiB, mirrored over the whole address space (so that the registers of a real
/// XML, at any address, read fuzzed values); reads and writes past its end are errors, as a camera's
/// INVALID_ADDRESS.
struct Mem(Vec<u8>);

const MIRROR: u64 = 4096;

impl Port for Mem {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<(), GigeError> {
        let a = (address % MIRROR) as usize;
        let src = a
            .checked_add(buf.len())
            .and_then(|end| self.0.get(a..end))
            .ok_or_else(|| GigeError::Other("INVALID_ADDRESS".into()))?;
        buf.copy_from_slice(src);
        Ok(())
    }

    fn write(&mut self, address: u64, data: &[u8]) -> Result<(), GigeError> {
        let a = (address % MIRROR) as usize;
        let dst = a
            .checked_add(data.len())
            .and_then(|end| self.0.get_mut(a..end))
            .ok_or_else(|| GigeError::Other("INVALID_ADDRESS".into()))?;
        dst.copy_from_slice(data);
        Ok(())
    }
}

fuzz_target!(|data: &[u8]| {
    // Two bytes of XML length, the XML, then the register memory (at most 4 KiB).
    let [l0, l1, rest @ ..] = data else {
        return;
    };
    let n = usize::from(u16::from_le_bytes([*l0, *l1])).min(rest.len());
    let (doc, regs) = rest.split_at(n);
    let text = String::from_utf8_lossy(doc);
    if let Ok(u) = url::LocalUrl::parse(&text) {
        assert!(u.length > 0 && u.length <= url::MAX_XML_BYTES);
        let _ = url::xml_text(&u, regs);
    }
    if let Ok(x) = url::unzip_first(doc) {
        assert!(x.len() <= url::MAX_XML_BYTES);
    }
    let Ok(mut map) = NodeMap::parse(&text) else {
        return;
    };
    let mut mem = Mem(regs[..regs.len().min(MIRROR as usize)].to_vec());
    let mut names: Vec<String> = map.names().map(str::to_string).collect();
    names.sort();
    for (i, name) in names.iter().enumerate() {
        let _ = map.get_int(name, &mut mem);
        let _ = map.get_float(name, &mut mem);
        let _ = map.get_enum(name, &mut mem);
        let _ = map.get_string(name, &mut mem);
        let _ = map.range(name, &mut mem);
        let v = mem.0.get(i).copied().map_or(1, i64::from);
        let _ = map.set_int(name, v, &mut mem);
        let _ = map.set_float(name, v as f64 * 0.5, &mut mem);
        let _ = map.set_enum(name, "On", &mut mem);
        let _ = map.execute(name, &mut mem);
    }
});
