//! Which YOLO head a model has, read from its output shapes and the metadata ultralytics writes.
//!
//! ultralytics' ONNX export (ultralytics/engine/exporter.py) stores `names` (a Python dict literal
//! `{0: 'tomato', ...}`), `stride`, `imgsz` (`[h, w]`), `task` (`detect`, `segment`, ...) and `args`
//! (with `nms`) as custom metadata. The original YOLOv5 export stores none of it, so the shapes decide:
//!
//! | layout | outputs |
//! |---|---|
//! | anchor-free (v8, v11) | `[1, 4 + nc, N]`: cx, cy, w, h, class scores (sigmoid applied), no objectness |
//! | objectness (v5) | `[1, N, 5 + nc]`: cx, cy, w, h, objectness, class probabilities |
//! | segment (v8-seg, v11-seg) | `[1, 4 + nc + nm, N]` and prototypes `[1, nm, H/4, W/4]` |
//! | NMS inside | `[1, K, 6]`: x1, y1, x2, y2, score, class (`nms=True` or end-to-end heads) |
//!
//! N, the number of candidates, is `sum (H/s)(W/s)` over strides 8, 16, 32 for the anchor-free heads and
//! three times that for YOLOv5; a dynamic (`-1`) N is taken from each run's output.

use super::DetectError;
use std::path::Path;

/// The head, with its class count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    AnchorFree { classes: usize },
    Objectness { classes: usize },
    Segment { classes: usize, coefficients: usize },
    NmsInside { classes: Option<usize>, rows: usize },
}

impl Layout {
    pub fn name(&self) -> &'static str {
        match self {
            Layout::AnchorFree { .. } => "anchor-free [1, 4+nc, N] (YOLOv8/YOLO11 detect)",
            Layout::Objectness { .. } => "objectness [1, N, 5+nc] (YOLOv5)",
            Layout::Segment { .. } => "segment [1, 4+nc+32, N] + prototypes (YOLOv8/YOLO11-seg)",
            Layout::NmsInside { .. } => "NMS inside [1, K, 6]",
        }
    }

    pub fn classes(&self) -> Option<usize> {
        match *self {
            Layout::AnchorFree { classes }
            | Layout::Objectness { classes }
            | Layout::Segment { classes, .. } => Some(classes),
            Layout::NmsInside { classes, .. } => classes,
        }
    }
}

/// What ultralytics wrote into the file (all optional: YOLOv5's export writes none of it).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Metadata {
    pub names: Option<Vec<String>>,
    pub task: Option<String>,
    pub stride: Option<u32>,
    /// `[h, w]`
    pub imgsz: Option<[u32; 2]>,
    /// `args` has `nms: True`, or `end2end` is `True`.
    pub nms: bool,
}

impl Metadata {
    /// From the custom metadata entries; a value that does not parse is an error naming key and value.
    pub fn parse(get: impl Fn(&str) -> Option<String>, path: &Path) -> Result<Self, DetectError> {
        let bad = |key: &str, value: &str, why: &str| DetectError::Model {
            path: path.to_path_buf(),
            reason: format!("metadata {key} = {value:?}: {why}"),
        };
        let names = match get("names") {
            Some(v) => Some(parse_names(&v).map_err(|e| bad("names", &v, &e))?),
            None => None,
        };
        let stride = match get("stride") {
            Some(v) => Some(
                v.trim()
                    .parse()
                    .map_err(|_| bad("stride", &v, "not an integer"))?,
            ),
            None => None,
        };
        let imgsz = match get("imgsz") {
            Some(v) => Some(parse_imgsz(&v).ok_or_else(|| bad("imgsz", &v, "not [h, w]"))?),
            None => None,
        };
        let args = get("args").unwrap_or_default();
        let nms = get("end2end").is_some_and(|v| v.trim() == "True")
            || args.replace(' ', "").contains("'nms':True");
        Ok(Self {
            names,
            task: get("task"),
            stride,
            imgsz,
            nms,
        })
    }
}

/// `{0: 'tomato', 1: "goji's"}` -> names in index order; the indices must be 0..n.
pub fn parse_names(s: &str) -> Result<Vec<String>, String> {
    let body = s
        .trim()
        .strip_prefix('{')
        .and_then(|b| b.strip_suffix('}'))
        .ok_or("not a {index: 'name'} dict")?;
    let mut out: Vec<(usize, String)> = Vec::new();
    let mut rest = body.trim();
    while !rest.is_empty() {
        let colon = rest.find(':').ok_or("an entry without ':'")?;
        let index: usize = rest[..colon]
            .trim()
            .parse()
            .map_err(|_| format!("index {:?} is not an integer", rest[..colon].trim()))?;
        let after = rest[colon + 1..].trim_start();
        let quote = after
            .chars()
            .next()
            .filter(|c| *c == '\'' || *c == '"')
            .ok_or("a name without quotes")?;
        let mut name = String::new();
        let mut chars = after[1..].char_indices();
        let end = loop {
            match chars.next() {
                Some((_, '\\')) => {
                    if let Some((_, c)) = chars.next() {
                        name.push(c);
                    }
                }
                Some((i, c)) if c == quote => break i + 1,
                Some((_, c)) => name.push(c),
                None => return Err("an unterminated name".into()),
            }
        };
        out.push((index, name));
        rest = after[1 + end..].trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    out.sort_by_key(|(i, _)| *i);
    if out.iter().enumerate().any(|(k, (i, _))| k != *i) {
        return Err("indices are not 0, 1, 2, ...".into());
    }
    Ok(out.into_iter().map(|(_, n)| n).collect())
}

fn parse_imgsz(s: &str) -> Option<[u32; 2]> {
    let body = s.trim().strip_prefix('[')?.strip_suffix(']')?;
    let v: Vec<u32> = body
        .split(',')
        .map(|x| x.trim().parse().ok())
        .collect::<Option<_>>()?;
    match v[..] {
        [h, w] => Some([h, w]),
        [s] => Some([s, s]),
        _ => None,
    }
}

/// Candidates of an anchor-free head at this input size: strides 8, 16, 32.
pub fn cells(input_height: usize, input_width: usize) -> usize {
    [8, 16, 32]
        .iter()
        .map(|s| (input_height / s) * (input_width / s))
        .sum()
}

/// Reads the head from the output shapes (`-1` for a dynamic dimension), the input size and the metadata.
pub fn detect_layout(
    outputs: &[Vec<i64>],
    input_hw: (usize, usize),
    meta: &Metadata,
    path: &Path,
) -> Result<Layout, DetectError> {
    let unknown = |why: String| DetectError::UnknownLayout {
        path: path.to_path_buf(),
        shapes: outputs
            .iter()
            .map(|s| format!("{s:?}"))
            .collect::<Vec<_>>()
            .join(" "),
        reason: why,
    };
    let nc_meta = meta.names.as_ref().map(Vec::len);
    let first = outputs
        .first()
        .ok_or_else(|| unknown("no outputs".into()))?;
    if first.len() != 3 || first[0] > 1 {
        return Err(unknown(
            "the first output is not [1, a, b] as a YOLO head's is".into(),
        ));
    }
    let (a, b) = (first[1], first[2]);
    if meta
        .task
        .as_deref()
        .is_some_and(|t| t != "detect" && t != "segment")
    {
        return Err(unknown(format!(
            "task {:?} is not detect or segment",
            meta.task.as_deref().unwrap_or_default()
        )));
    }
    if let Some(protos) = outputs.get(1) {
        if protos.len() != 4 || protos[1] <= 0 {
            return Err(unknown(
                "a second output that is not prototypes [1, nm, H/4, W/4]".into(),
            ));
        }
        let nm = protos[1] as usize;
        if a <= (4 + nm) as i64 {
            return Err(unknown(format!(
                "segment head: {a} rows leave no class rows after 4 box rows and {nm} mask coefficients"
            )));
        }
        return Ok(Layout::Segment {
            classes: a as usize - 4 - nm,
            coefficients: nm,
        });
    }
    if meta.task.as_deref() == Some("segment") {
        return Err(unknown("task segment but no prototype output".into()));
    }
    let anchor_free_n = cells(input_hw.0, input_hw.1) as i64;
    // Channels first: few rows, many candidates (or the metadata's class count says so).
    let channels_first = match nc_meta {
        Some(nc) if a == 4 + nc as i64 => true,
        _ => a > 4 && (b == -1 || a < b) && !(b == 6 && meta.nms),
    };
    if channels_first {
        return Ok(Layout::AnchorFree {
            classes: a as usize - 4,
        });
    }
    if b == 6 && (meta.nms || a != 3 * anchor_free_n) {
        return Ok(Layout::NmsInside {
            classes: nc_meta,
            rows: a.max(0) as usize,
        });
    }
    if b > 5 {
        return Ok(Layout::Objectness {
            classes: b as usize - 5,
        });
    }
    Err(unknown(
        "neither [1, 4+nc, N], [1, N, 5+nc], [1, K, 6] nor a segment head".into(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("m.onnx")
    }

    fn meta(nc: Option<usize>, nms: bool) -> Metadata {
        Metadata {
            names: nc.map(|n| (0..n).map(|i| i.to_string()).collect()),
            nms,
            ..Default::default()
        }
    }

    #[test]
    fn ultralytics_names_parse_in_index_order_with_quotes_of_either_kind() {
        let n = parse_names("{1: \"goji's\", 0: 'tomato', 2: 'a, b'}").unwrap();
        assert_eq!(n, ["tomato", "goji's", "a, b"]);
        assert!(
            parse_names("{0: 'a', 2: 'b'}")
                .unwrap_err()
                .contains("indices")
        );
        assert!(parse_names("[0, 1]").is_err());
        assert_eq!(parse_imgsz("[256, 320]"), Some([256, 320]));
    }

    #[test]
    fn the_four_layouts_of_the_shared_exports_are_told_apart() {
        let hw = (640, 640);
        let l = |o: &[Vec<i64>], m: &Metadata| detect_layout(o, hw, m, p()).unwrap();
        assert_eq!(
            l(&[vec![1, 8, 8400]], &meta(Some(4), false)),
            Layout::AnchorFree { classes: 4 }
        );
        assert_eq!(
            l(
                &[vec![1, 116, 8400], vec![1, 32, 160, 160]],
                &meta(Some(80), false)
            ),
            Layout::Segment {
                classes: 80,
                coefficients: 32
            }
        );
        assert_eq!(
            l(&[vec![1, 25200, 85]], &Metadata::default()),
            Layout::Objectness { classes: 80 }
        );
        assert_eq!(
            l(&[vec![1, 300, 6]], &meta(Some(80), true)),
            Layout::NmsInside {
                classes: Some(80),
                rows: 300
            }
        );
        // A one-class YOLOv5 has six columns too: its candidate count tells it from an NMS export.
        assert_eq!(
            l(&[vec![1, 25200, 6]], &Metadata::default()),
            Layout::Objectness { classes: 1 }
        );
        // Dynamic candidates, two classes: [1, 6, -1] is channels first.
        assert_eq!(
            l(&[vec![1, 6, -1]], &meta(Some(2), false)),
            Layout::AnchorFree { classes: 2 }
        );
    }

    #[test]
    fn shapes_that_are_no_yolo_head_are_refused_with_the_shapes() {
        let e = detect_layout(&[vec![1, 1000]], (224, 224), &Metadata::default(), p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.onnx") && e.contains("[1, 1000]"), "{e}");
        let pose = Metadata {
            task: Some("pose".into()),
            ..Default::default()
        };
        let e = detect_layout(&[vec![1, 56, 8400]], (640, 640), &pose, p()).unwrap_err();
        assert!(e.to_string().contains("pose"), "{e}");
    }
}
