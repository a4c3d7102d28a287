//! GenICam GenApi: the camera's XML node map and the evaluation of its nodes (GenICam Standard 2.x,
//! chapter 2 "GenApi"; GigE Vision 2.x, 28.x says where the XML is).
//!
//! Supported node kinds: Integer, Float, Boolean, Command, Enumeration (with EnumEntry), IntReg,
//! MaskedIntReg, StructReg/StructEntry, FloatReg, StringReg, IntSwissKnife, SwissKnife, Converter,
//! IntConverter; `pValue`, `Value`, `pMin`/`pMax`/`Min`/`Max`, `pIndex` with `Offset` (how selectors reach
//! their registers), `pAddress`, and Group nesting. Nothing is cached: every read reaches the device, so
//! a harvester never acts on a stale value. Evaluation depth is bounded, so a cyclic XML is an error.

pub mod formula;
pub mod url;

use super::{GigeError, Result};
use std::collections::HashMap;

const MAX_DEPTH: u32 = 32;
/// Node evaluations one top-level call may make: nodes that each refer to another twice would
/// otherwise take 2^MAX_DEPTH steps (a hostile or broken XML must fail, not hang).
const MAX_STEPS: u32 = 10_000;

/// Register access the nodes evaluate against (the camera's memory through GVCP).
pub trait Port {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<()>;
    fn write(&mut self, address: u64, data: &[u8]) -> Result<()>;
}

/// One element under a node: `<tag Name=".." Offset="..">text</tag>`.
#[derive(Clone, Debug)]
struct Prop {
    tag: String,
    text: String,
    name: Option<String>,
    offset: Option<String>,
}

/// One node: its kind (the element name), properties and enumeration entries.
#[derive(Clone, Debug)]
struct Node {
    kind: String,
    props: Vec<Prop>,
    /// EnumEntry name and value, for Enumeration nodes.
    entries: Vec<(String, i64)>,
}

impl Node {
    fn get(&self, tag: &str) -> Option<&str> {
        self.props
            .iter()
            .find(|p| p.tag == tag)
            .map(|p| p.text.as_str())
    }
}

/// The parsed XML: every node by name, plus the values of register-less nodes written so far.
#[derive(Clone, Debug)]
pub struct NodeMap {
    nodes: HashMap<String, Node>,
    local: HashMap<String, f64>,
    /// Evaluations since the current top-level call began (see [`MAX_STEPS`]).
    steps: u32,
    pub model: String,
    pub vendor: String,
}

fn gerr(msg: String) -> GigeError {
    GigeError::GenIcam(msg)
}

/// Parses an integer as GenICam writes them: decimal or 0x-hex, optionally negative.
pub fn parse_int(s: &str) -> Result<i64> {
    let t = s.trim();
    let (neg, t) = t.strip_prefix('-').map_or((false, t), |r| (true, r));
    let v = if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        u64::from_str_radix(h, 16).map(|v| v as i64)
    } else {
        t.parse::<i64>()
    }
    .map_err(|_| gerr(format!("{s:?} is not an integer")))?;
    Ok(if neg { v.wrapping_neg() } else { v })
}

fn parse_float(s: &str) -> Result<f64> {
    let t = s.trim();
    t.parse::<f64>()
        .or_else(|_| parse_int(t).map(|v| v as f64))
        .map_err(|_| gerr(format!("{s:?} is not a number")))
}

impl NodeMap {
    /// Parses a GenApi XML document; an unparseable document or a node without a name is an error.
    pub fn parse(xml: &str) -> Result<Self> {
        let doc = roxmltree::Document::parse(xml).map_err(|e| gerr(format!("XML: {e}")))?;
        let root = doc.root_element();
        if root.tag_name().name() != "RegisterDescription" {
            return Err(gerr(format!(
                "root element is <{}>, not <RegisterDescription>",
                root.tag_name().name()
            )));
        }
        let mut map = Self {
            nodes: HashMap::new(),
            local: HashMap::new(),
            steps: 0,
            model: root.attribute("ModelName").unwrap_or("").to_string(),
            vendor: root.attribute("VendorName").unwrap_or("").to_string(),
        };
        map.collect(root, 0)?;
        Ok(map)
    }

    fn collect(&mut self, parent: roxmltree::Node, depth: u32) -> Result<()> {
        if depth > MAX_DEPTH {
            return Err(gerr("Group nesting too deep".into()));
        }
        for el in parent.children().filter(|n| n.is_element()) {
            let kind = el.tag_name().name();
            if kind == "Group" {
                self.collect(el, depth + 1)?;
                continue;
            }
            let props = props_of(el);
            if kind == "StructReg" {
                // A StructReg has no name of its own (only a Comment); each StructEntry is a MaskedIntReg sharing the StructReg's address, length, port.
                for entry in el.children().filter(|n| n.has_tag_name("StructEntry")) {
                    let ename = entry
                        .attribute("Name")
                        .ok_or_else(|| gerr("<StructEntry> without a Name".into()))?;
                    let mut p = props.clone();
                    p.extend(props_of(entry));
                    self.nodes.insert(
                        ename.to_string(),
                        Node {
                            kind: "MaskedIntReg".into(),
                            props: p,
                            entries: vec![],
                        },
                    );
                }
                continue;
            }
            let name = el
                .attribute("Name")
                .ok_or_else(|| gerr(format!("<{kind}> without a Name")))?
                .to_string();
            let mut entries = Vec::new();
            for entry in el.children().filter(|n| n.has_tag_name("EnumEntry")) {
                let ename = entry
                    .attribute("Name")
                    .ok_or_else(|| gerr(format!("EnumEntry of {name} without a Name")))?;
                let value = entry
                    .children()
                    .find(|n| n.has_tag_name("Value"))
                    .and_then(|n| n.text())
                    .ok_or_else(|| gerr(format!("EnumEntry {ename} of {name} without a Value")))?;
                entries.push((ename.to_string(), parse_int(value)?));
            }
            self.nodes.insert(
                name,
                Node {
                    kind: kind.to_string(),
                    props,
                    entries,
                },
            );
        }
        Ok(())
    }

    /// The names of every node, in no particular order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.nodes.keys().map(String::as_str)
    }

    /// Whether the XML declares `name`.
    pub fn has(&self, name: &str) -> bool {
        self.nodes.contains_key(name)
    }

    fn node(&self, name: &str) -> Result<&Node> {
        self.nodes
            .get(name)
            .ok_or_else(|| gerr(format!("no node {name:?} in the camera's XML")))
    }

    /// The kind of a node (its element name), e.g. "Integer".
    pub fn kind(&self, name: &str) -> Result<&str> {
        Ok(&self.node(name)?.kind)
    }

    /// Reads an integer-valued feature (Integer, IntReg, Enumeration value, Boolean, ...).
    pub fn get_int(&mut self, name: &str, port: &mut dyn Port) -> Result<i64> {
        Ok(self.value(name, port, 0)?.round() as i64)
    }

    /// Reads a float-valued feature.
    pub fn get_float(&mut self, name: &str, port: &mut dyn Port) -> Result<f64> {
        self.value(name, port, 0)
    }

    /// Writes an integer feature, checked against its minimum and maximum.
    pub fn set_int(&mut self, name: &str, v: i64, port: &mut dyn Port) -> Result<()> {
        self.check_range(name, v as f64, port)?;
        self.set(name, v as f64, port, 0)
    }

    /// Writes a float feature, checked against its minimum and maximum.
    pub fn set_float(&mut self, name: &str, v: f64, port: &mut dyn Port) -> Result<()> {
        if !v.is_finite() {
            return Err(gerr(format!("{name} = {v}: not finite")));
        }
        self.check_range(name, v, port)?;
        self.set(name, v, port, 0)
    }

    /// The symbolic value of an Enumeration.
    pub fn get_enum(&mut self, name: &str, port: &mut dyn Port) -> Result<String> {
        let v = self.get_int(name, port)?;
        let node = self.node(name)?;
        node.entries
            .iter()
            .find(|(_, ev)| *ev == v)
            .map(|(n, _)| n.clone())
            .ok_or_else(|| gerr(format!("{name} has value {v}, which no EnumEntry declares")))
    }

    /// Sets an Enumeration by the name of one of its entries.
    pub fn set_enum(&mut self, name: &str, entry: &str, port: &mut dyn Port) -> Result<()> {
        let node = self.node(name)?;
        if node.kind != "Enumeration" {
            return Err(gerr(format!(
                "{name} is a {}, not an Enumeration",
                node.kind
            )));
        }
        let v = node
            .entries
            .iter()
            .find(|(n, _)| n == entry)
            .map(|(_, v)| *v)
            .ok_or_else(|| {
                let names: Vec<&str> = node.entries.iter().map(|(n, _)| n.as_str()).collect();
                gerr(format!(
                    "{name} has no entry {entry:?} (entries: {})",
                    names.join(", ")
                ))
            })?;
        self.set(name, v as f64, port, 0)
    }

    /// Executes a Command node: writes its CommandValue to its pValue.
    pub fn execute(&mut self, name: &str, port: &mut dyn Port) -> Result<()> {
        let node = self.node(name)?;
        if node.kind != "Command" {
            return Err(gerr(format!("{name} is a {}, not a Command", node.kind)));
        }
        self.set(name, 0.0, port, 0)
    }

    /// Reads a string feature (StringReg).
    pub fn get_string(&mut self, name: &str, port: &mut dyn Port) -> Result<String> {
        let node = self.node(name)?.clone();
        if node.kind != "StringReg" {
            return Err(gerr(format!("{name} is a {}, not a StringReg", node.kind)));
        }
        let (addr, len) = self.address(&node, name, port, 0)?;
        let mut buf = vec![0; len];
        port.read(addr, &mut buf)?;
        let end = buf.iter().position(|&b| b == 0).unwrap_or(len);
        Ok(String::from_utf8_lossy(&buf[..end]).into_owned())
    }

    /// The (min, max) of an Integer or Float, where it declares them.
    pub fn range(&mut self, name: &str, port: &mut dyn Port) -> Result<(Option<f64>, Option<f64>)> {
        self.range_at(name, port, 0)
    }

    fn range_at(
        &mut self,
        name: &str,
        port: &mut dyn Port,
        depth: u32,
    ) -> Result<(Option<f64>, Option<f64>)> {
        let d = self.deeper(depth, name)?;
        let node = self.node(name)?.clone();
        let bound =
            |this: &mut Self, lit: &str, ptr: &str, port: &mut dyn Port| -> Result<Option<f64>> {
                if let Some(p) = node.get(ptr) {
                    return this.value(p, port, d).map(Some);
                }
                node.get(lit).map(parse_float).transpose()
            };
        let min = bound(self, "Min", "pMin", port)?;
        let max = bound(self, "Max", "pMax", port)?;
        // A Float or Integer over a register: the register's own range applies.
        if min.is_none()
            && max.is_none()
            && let Some(p) = node.get("pValue")
            && matches!(self.kind(p)?, "Integer" | "Float")
        {
            return self.range_at(p, port, d);
        }
        Ok((min, max))
    }

    fn check_range(&mut self, name: &str, v: f64, port: &mut dyn Port) -> Result<()> {
        let (min, max) = self.range(name, port)?;
        if min.is_some_and(|m| v < m) || max.is_some_and(|m| v > m) {
            return Err(gerr(format!(
                "{name} = {v} is outside [{}, {}]",
                min.map_or("-inf".into(), |m| m.to_string()),
                max.map_or("inf".into(), |m| m.to_string())
            )));
        }
        Ok(())
    }

    /// The depth of a nested evaluation, counted against [`MAX_DEPTH`] and [`MAX_STEPS`]; depth 0
    /// starts a new top-level call.
    fn deeper(&mut self, depth: u32, name: &str) -> Result<u32> {
        if depth == 0 {
            self.steps = 0;
        }
        self.steps += 1;
        if depth >= MAX_DEPTH || self.steps > MAX_STEPS {
            return Err(gerr(format!(
                "{name}: nodes refer to each other too deeply or too often (a cycle?)"
            )));
        }
        Ok(depth + 1)
    }

    /// Address and length of a register node: sum of Address/pAddress, plus pIndex * Offset.
    fn address(
        &mut self,
        node: &Node,
        name: &str,
        port: &mut dyn Port,
        depth: u32,
    ) -> Result<(u64, usize)> {
        let d = self.deeper(depth, name)?;
        let mut addr: i64 = 0;
        let mut any = false;
        for p in &node.props {
            match p.tag.as_str() {
                "Address" => {
                    addr = addr.wrapping_add(parse_int(&p.text)?);
                    any = true;
                }
                "pAddress" => {
                    addr = addr.wrapping_add(self.value(&p.text, port, d)? as i64);
                    any = true;
                }
                "pIndex" => {
                    let idx = self.value(&p.text, port, d)? as i64;
                    let off = p.offset.as_deref().map(parse_int).transpose()?.unwrap_or(0);
                    addr = addr.wrapping_add(idx.wrapping_mul(off));
                }
                _ => {}
            }
        }
        if !any {
            return Err(gerr(format!("{name}: register without an Address")));
        }
        let len = node.get("Length").map(parse_int).transpose()?.unwrap_or(4);
        if !(1..=1 << 20).contains(&len) || addr < 0 {
            return Err(gerr(format!(
                "{name}: address 0x{addr:x} length {len} out of range"
            )));
        }
        Ok((addr as u64, len as usize))
    }

    fn big_endian(node: &Node) -> bool {
        node.get("Endianess")
            .is_none_or(|e| e.trim() == "BigEndian")
    }

    /// Bit position (from the LSB) and width of a MaskedIntReg, from Bit or LSB/MSB (MSB-0 numbering
    /// for big-endian registers, as GenICam 2.8.x says).
    fn mask(node: &Node, name: &str, len: usize) -> Result<(u32, u32)> {
        let bits = (len * 8) as i64;
        let (lsb, msb) = if let Some(b) = node.get("Bit") {
            let b = parse_int(b)?;
            (b, b)
        } else {
            let lsb = node.get("LSB").map(parse_int).transpose()?.unwrap_or(0);
            let msb = node.get("MSB").map(parse_int).transpose()?.unwrap_or(lsb);
            (lsb, msb)
        };
        let (shift, width) = if Self::big_endian(node) {
            (bits - 1 - lsb, lsb - msb + 1)
        } else {
            (lsb, msb - lsb + 1)
        };
        if shift < 0 || width < 1 || shift + width > bits || bits > 64 {
            return Err(gerr(format!(
                "{name}: bits LSB {lsb} MSB {msb} do not fit {len} bytes"
            )));
        }
        Ok((shift as u32, width as u32))
    }

    fn read_raw(
        &mut self,
        node: &Node,
        name: &str,
        port: &mut dyn Port,
        depth: u32,
    ) -> Result<(u64, usize, u64)> {
        let (addr, len) = self.address(node, name, port, depth)?;
        if len > 8 {
            return Err(gerr(format!("{name}: {len}-byte register is not a number")));
        }
        let mut buf = [0u8; 8];
        port.read(addr, &mut buf[..len])?;
        let raw = if Self::big_endian(node) {
            buf[..len]
                .iter()
                .fold(0u64, |a, &b| (a << 8) | u64::from(b))
        } else {
            buf[..len]
                .iter()
                .rev()
                .fold(0u64, |a, &b| (a << 8) | u64::from(b))
        };
        Ok((addr, len, raw))
    }

    fn write_raw(node: &Node, addr: u64, len: usize, raw: u64, port: &mut dyn Port) -> Result<()> {
        let be = raw.to_be_bytes();
        let mut bytes = be[8 - len..].to_vec();
        if !Self::big_endian(node) {
            bytes.reverse();
        }
        port.write(addr, &bytes)
    }

    fn signed(node: &Node) -> bool {
        node.get("Sign").is_some_and(|s| s.trim() == "Signed")
    }

    fn sign_extend(v: u64, bits: u32) -> i64 {
        if bits >= 64 {
            return v as i64;
        }
        let shift = 64 - bits;
        ((v << shift) as i64) >> shift
    }

    fn formula_vars(
        &mut self,
        node: &Node,
        port: &mut dyn Port,
        depth: u32,
    ) -> Result<HashMap<String, f64>> {
        let mut vars = HashMap::new();
        for p in &node.props {
            let Some(var) = &p.name else { continue };
            let v = match p.tag.as_str() {
                "pVariable" => self.value(&p.text, port, depth)?,
                "Constant" => parse_float(&p.text)?,
                _ => continue,
            };
            vars.insert(var.clone(), v);
        }
        Ok(vars)
    }

    fn formula(node: &Node, tag: &str, name: &str, vars: &HashMap<String, f64>) -> Result<f64> {
        let f = node
            .get(tag)
            .ok_or_else(|| gerr(format!("{name}: no <{tag}>")))?;
        let int_mode = matches!(node.kind.as_str(), "IntSwissKnife" | "IntConverter");
        formula::eval(f, &|v| vars.get(v).copied(), int_mode)
            .map_err(|e| gerr(format!("{name}: {e}")))
    }

    /// The numeric value of any node that has one.
    fn value(&mut self, name: &str, port: &mut dyn Port, depth: u32) -> Result<f64> {
        let d = self.deeper(depth, name)?;
        let node = self.node(name)?.clone();
        match node.kind.as_str() {
            "Integer" | "Float" | "Enumeration" | "Boolean" => {
                if let Some(p) = node.get("pValue") {
                    self.value(p, port, d)
                } else if let Some(v) = self.local.get(name) {
                    Ok(*v)
                } else if let Some(v) = node.get("Value") {
                    parse_float(v)
                } else {
                    Err(gerr(format!("{name}: neither pValue nor Value")))
                }
            }
            "IntReg" => {
                let (_, len, raw) = self.read_raw(&node, name, port, d)?;
                Ok(if Self::signed(&node) {
                    Self::sign_extend(raw, len as u32 * 8) as f64
                } else {
                    raw as f64
                })
            }
            "MaskedIntReg" => {
                let (_, len, raw) = self.read_raw(&node, name, port, d)?;
                let (shift, width) = Self::mask(&node, name, len)?;
                let v = (raw >> shift) & (u64::MAX >> (64 - width));
                Ok(if Self::signed(&node) {
                    Self::sign_extend(v, width) as f64
                } else {
                    v as f64
                })
            }
            "FloatReg" => {
                let (_, len, raw) = self.read_raw(&node, name, port, d)?;
                match len {
                    4 => Ok(f64::from(f32::from_bits(raw as u32))),
                    8 => Ok(f64::from_bits(raw)),
                    _ => Err(gerr(format!("{name}: FloatReg of {len} bytes"))),
                }
            }
            "IntSwissKnife" | "SwissKnife" => {
                let vars = self.formula_vars(&node, port, d)?;
                Self::formula(&node, "Formula", name, &vars)
            }
            "Converter" | "IntConverter" => {
                let p = node
                    .get("pValue")
                    .ok_or_else(|| gerr(format!("{name}: no pValue")))?;
                let mut vars = self.formula_vars(&node, port, d)?;
                vars.insert("TO".into(), self.value(p, port, d)?);
                Self::formula(&node, "FormulaFrom", name, &vars)
            }
            k => Err(gerr(format!("{name}: a {k} has no numeric value"))),
        }
    }

    fn set(&mut self, name: &str, v: f64, port: &mut dyn Port, depth: u32) -> Result<()> {
        let d = self.deeper(depth, name)?;
        let node = self.node(name)?.clone();
        if node.get("AccessMode").is_some_and(|m| m.trim() == "RO") {
            return Err(gerr(format!("{name} is read-only")));
        }
        match node.kind.as_str() {
            "Integer" | "Float" | "Enumeration" => {
                if let Some(p) = node.get("pValue") {
                    self.set(p, v, port, d)
                } else {
                    self.local.insert(name.to_string(), v);
                    Ok(())
                }
            }
            "Boolean" => {
                let on = node
                    .get("OnValue")
                    .map(parse_float)
                    .transpose()?
                    .unwrap_or(1.0);
                let off = node
                    .get("OffValue")
                    .map(parse_float)
                    .transpose()?
                    .unwrap_or(0.0);
                let p = node
                    .get("pValue")
                    .ok_or_else(|| gerr(format!("{name}: no pValue")))?;
                self.set(p, if v != 0.0 { on } else { off }, port, d)
            }
            "Command" => {
                let cv = match (node.get("pCommandValue"), node.get("CommandValue")) {
                    (Some(p), _) => self.value(p, port, d)?,
                    (None, Some(c)) => parse_float(c)?,
                    (None, None) => return Err(gerr(format!("{name}: no CommandValue"))),
                };
                let p = node
                    .get("pValue")
                    .ok_or_else(|| gerr(format!("{name}: no pValue")))?;
                self.set(p, cv, port, d)
            }
            "IntReg" => {
                let (addr, len) = self.address(&node, name, port, d)?;
                if len > 8 {
                    return Err(gerr(format!("{name}: {len}-byte register is not a number")));
                }
                let raw = (v.round() as i64) as u64;
                let bits = len * 8;
                let fits = if Self::signed(&node) {
                    bits == 64 || Self::sign_extend(raw, bits as u32) == raw as i64
                } else {
                    bits == 64 || raw >> bits == 0
                };
                if !fits {
                    return Err(gerr(format!(
                        "{name} = {v} does not fit its {len}-byte register"
                    )));
                }
                let mask = if bits == 64 {
                    u64::MAX
                } else {
                    (1u64 << bits) - 1
                };
                Self::write_raw(&node, addr, len, raw & mask, port)
            }
            "MaskedIntReg" => {
                let (addr, len, old) = self.read_raw(&node, name, port, d)?;
                let (shift, width) = Self::mask(&node, name, len)?;
                let field = u64::MAX >> (64 - width);
                let raw = (v.round() as i64) as u64;
                if !Self::signed(&node) && raw & !field != 0 {
                    return Err(gerr(format!("{name} = {v} does not fit its {width} bits")));
                }
                let new = (old & !(field << shift)) | ((raw & field) << shift);
                Self::write_raw(&node, addr, len, new, port)
            }
            "FloatReg" => {
                let (addr, len) = self.address(&node, name, port, d)?;
                let raw = match len {
                    4 => u64::from((v as f32).to_bits()),
                    8 => v.to_bits(),
                    _ => return Err(gerr(format!("{name}: FloatReg of {len} bytes"))),
                };
                Self::write_raw(&node, addr, len, raw, port)
            }
            "Converter" | "IntConverter" => {
                let p = node
                    .get("pValue")
                    .ok_or_else(|| gerr(format!("{name}: no pValue")))?
                    .to_string();
                let mut vars = self.formula_vars(&node, port, d)?;
                vars.insert("FROM".into(), v);
                let to = Self::formula(&node, "FormulaTo", name, &vars)?;
                self.set(&p, to, port, d)
            }
            k => Err(gerr(format!("{name}: a {k} cannot be written"))),
        }
    }
}

fn props_of(el: roxmltree::Node) -> Vec<Prop> {
    el.children()
        .filter(|n| {
            n.is_element() && !n.has_tag_name("EnumEntry") && !n.has_tag_name("StructEntry")
        })
        .map(|n| Prop {
            tag: n.tag_name().name().to_string(),
            text: n.text().unwrap_or("").trim().to_string(),
            name: n.attribute("Name").map(str::to_string),
            offset: n.attribute("Offset").map(str::to_string),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A register file in memory.
    struct Mem(Vec<u8>);

    impl Port for Mem {
        fn read(&mut self, a: u64, buf: &mut [u8]) -> Result<()> {
            let a = a as usize;
            buf.copy_from_slice(
                self.0
                    .get(a..a + buf.len())
                    .ok_or_else(|| gerr("out of memory".into()))?,
            );
            Ok(())
        }
        fn write(&mut self, a: u64, data: &[u8]) -> Result<()> {
            let a = a as usize;
            self.0
                .get_mut(a..a + data.len())
                .ok_or_else(|| gerr("out of memory".into()))?
                .copy_from_slice(data);
            Ok(())
        }
    }

    const XML: &str = r#"<RegisterDescription ModelName="T" VendorName="V">
      <Integer Name="Width"><pValue>WidthReg</pValue><Min>8</Min><pMax>MaxW</pMax></Integer>
      <IntReg Name="WidthReg"><Address>0x10</Address><Length>4</Length><AccessMode>RW</AccessMode><pPort>Device</pPort><Sign>Unsigned</Sign><Endianess>BigEndian</Endianess></IntReg>
      <Integer Name="MaxW"><Value>4096</Value></Integer>
      <MaskedIntReg Name="Flag"><Address>0x14</Address><Length>4</Length><AccessMode>RW</AccessMode><LSB>31</LSB><MSB>24</MSB></MaskedIntReg>
      <Float Name="Exposure"><pValue>ExpConv</pValue></Float>
      <Converter Name="ExpConv"><FormulaTo>FROM * 10</FormulaTo><FormulaFrom>TO / 10</FormulaFrom><pValue>WidthReg2</pValue></Converter>
      <IntReg Name="WidthReg2"><Address>0x18</Address><Length>4</Length><AccessMode>RW</AccessMode></IntReg>
      <FloatReg Name="Gain"><Address>0x1C</Address><Length>4</Length><AccessMode>RW</AccessMode></FloatReg>
      <Enumeration Name="Mode"><EnumEntry Name="A"><Value>0</Value></EnumEntry><EnumEntry Name="B"><Value>2</Value></EnumEntry><pValue>Flag</pValue></Enumeration>
      <IntSwissKnife Name="Twice"><pVariable Name="W">Width</pVariable><Formula>W * 2</Formula></IntSwissKnife>
      <Command Name="Go"><pValue>WidthReg2</pValue><CommandValue>1</CommandValue></Command>
      <Integer Name="Loop"><pValue>Loop</pValue></Integer>
    </RegisterDescription>"#;

    #[test]
    fn evaluates_the_node_kinds_a_harvester_uses() {
        let mut m = NodeMap::parse(XML).unwrap();
        let mut mem = Mem(vec![0; 64]);
        m.set_int("Width", 640, &mut mem).unwrap();
        assert_eq!(&mem.0[0x10..0x14], &640u32.to_be_bytes());
        assert_eq!(m.get_int("Twice", &mut mem).unwrap(), 1280);
        assert!(m.set_int("Width", 4, &mut mem).is_err());
        assert!(m.set_int("Width", 5000, &mut mem).is_err());
        m.set_enum("Mode", "B", &mut mem).unwrap();
        assert_eq!(mem.0[0x17], 2);
        assert_eq!(m.get_enum("Mode", &mut mem).unwrap(), "B");
        assert!(m.set_enum("Mode", "C", &mut mem).is_err());
        m.set_float("Exposure", 12.5, &mut mem).unwrap();
        assert_eq!(&mem.0[0x18..0x1C], &125u32.to_be_bytes());
        assert_eq!(m.get_float("Exposure", &mut mem).unwrap(), 12.5);
        m.set_float("Gain", 1.5, &mut mem).unwrap();
        assert_eq!(m.get_float("Gain", &mut mem).unwrap(), 1.5);
        m.execute("Go", &mut mem).unwrap();
        assert_eq!(m.get_int("WidthReg2", &mut mem).unwrap(), 1);
        assert!(m.get_int("Loop", &mut mem).is_err());
        assert!(m.get_int("Nope", &mut mem).is_err());
    }

    #[test]
    fn malformed_xml_is_an_error() {
        assert!(NodeMap::parse("<RegisterDescription><Integer/></RegisterDescription>").is_err());
        assert!(NodeMap::parse("<Other/>").is_err());
        assert!(NodeMap::parse("<RegisterDescription").is_err());
    }
}
