//! Mask-box files: boxes (hands, moving objects) whose keypoints are ignored, as the OCT
//! pipeline masks them. JSON, boxes as `[x0, y0, x1, y1]` in native pixels
//! (`x0 <= x1`, `y0 <= y1`; keypoints with `x0 <= x < x1` and `y0 <= y < y1` are dropped):
//!
//! * a pair: `{"a": [[x0, y0, x1, y1], …], "b": […]}` (either key may be left out);
//! * a clip: `{"<frame index>": [[…], …], …}` or a list with one list of boxes per frame.

use crate::error::{GeometryError, Result};
use crate::sift::MaskBox;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// Boxes of the two images of a pair.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PairMasks {
    /// Boxes of image A (the earlier frame).
    pub a: Vec<MaskBox>,
    /// Boxes of image B (the later frame).
    pub b: Vec<MaskBox>,
}

/// Boxes per frame index of a clip; frames without an entry are not masked.
pub type FrameMasks = BTreeMap<usize, Vec<MaskBox>>;

fn read_json(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).map_err(|source| GeometryError::Io { path: path.into(), source })?;
    serde_json::from_str(&text)
        .map_err(|e| GeometryError::BadMasks { path: path.into(), message: format!("not valid JSON: {e}") })
}

/// Parses a list of `[x0, y0, x1, y1]` boxes; `field` names it in errors.
fn boxes(v: &Value, field: &str) -> std::result::Result<Vec<MaskBox>, String> {
    let list = v.as_array().ok_or_else(|| format!("{field}: expected a list of [x0, y0, x1, y1] boxes"))?;
    list.iter()
        .enumerate()
        .map(|(i, b)| {
            let n: Option<Vec<f64>> = b.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect());
            match n.as_deref() {
                Some(&[x0, y0, x1, y1])
                    if b.as_array().map(Vec::len) == Some(4)
                        && [x0, y0, x1, y1].iter().all(|v| v.is_finite())
                        && x0 <= x1
                        && y0 <= y1 =>
                {
                    Ok(MaskBox { x0: x0 as f32, y0: y0 as f32, x1: x1 as f32, y1: y1 as f32 })
                }
                _ => Err(format!(
                    "{field}[{i}]: expected [x0, y0, x1, y1] with x0 <= x1 and y0 <= y1, got {b}"
                )),
            }
        })
        .collect()
}

/// Reads the boxes of a pair (`{"a": […], "b": […]}`).
pub fn load_pair_masks(path: &Path) -> Result<PairMasks> {
    let bad = |message: String| GeometryError::BadMasks { path: path.into(), message };
    let v = read_json(path)?;
    let obj = v.as_object().ok_or_else(|| bad("expected an object {\"a\": [...], \"b\": [...]}".into()))?;
    let mut out = PairMasks::default();
    for (k, val) in obj {
        match k.as_str() {
            "a" => out.a = boxes(val, "\"a\"").map_err(bad)?,
            "b" => out.b = boxes(val, "\"b\"").map_err(bad)?,
            other => return Err(bad(format!("unknown key \"{other}\" (expected \"a\" and \"b\")"))),
        }
    }
    Ok(out)
}

/// Reads the boxes of a clip: `{"<frame index>": […], …}` or `[[…], […], …]` (one list per
/// frame from frame 0).
pub fn load_clip_masks(path: &Path) -> Result<FrameMasks> {
    let bad = |message: String| GeometryError::BadMasks { path: path.into(), message };
    let v = read_json(path)?;
    let mut out = FrameMasks::new();
    match &v {
        Value::Object(obj) => {
            for (k, val) in obj {
                let frame: usize = k
                    .parse()
                    .map_err(|_| bad(format!("key \"{k}\": expected a frame index (0, 1, 2, ...)")))?;
                out.insert(frame, boxes(val, &format!("\"{k}\"")).map_err(bad)?);
            }
        }
        Value::Array(list) => {
            for (frame, val) in list.iter().enumerate() {
                out.insert(frame, boxes(val, &format!("[{frame}]")).map_err(bad)?);
            }
        }
        _ => return Err(bad("expected an object keyed by frame index or a list per frame".into())),
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(name: &str, text: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("madiff-masks-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn pair_and_clip_layouts() {
        let p = file("pair.json", r#"{"b": [[1, 2, 30.5, 40]], "a": []}"#);
        let m = load_pair_masks(&p).unwrap();
        assert!(m.a.is_empty());
        assert_eq!(m.b, vec![MaskBox { x0: 1.0, y0: 2.0, x1: 30.5, y1: 40.0 }]);
        let c =
            load_clip_masks(&file("clip.json", r#"{"3": [[0, 0, 5, 5], [6, 6, 9, 9]], "0": []}"#)).unwrap();
        assert_eq!((c.len(), c[&3].len(), c[&0].len()), (2, 2, 0));
        let l = load_clip_masks(&file("list.json", r#"[[], [[0, 0, 1, 1]]]"#)).unwrap();
        assert_eq!(l[&1][0].x1, 1.0);
    }

    #[test]
    fn bad_files_name_the_file_and_the_field() {
        let cases = [
            ("broken.json", "{\"a\": [[1, 2, 3, 4]", "not valid JSON"),
            ("key.json", r#"{"c": []}"#, "unknown key \"c\""),
            ("short.json", r#"{"a": [[1, 2, 3]]}"#, "\"a\"[0]"),
            ("order.json", r#"{"b": [[0, 0, 1, 1], [5, 0, 1, 1]]}"#, "\"b\"[1]"),
            ("text.json", r#"{"a": [["x", 0, 1, 1]]}"#, "\"a\"[0]"),
        ];
        for (name, text, want) in cases {
            let e = load_pair_masks(&file(name, text)).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(want), "{e}");
        }
        let e = load_clip_masks(&file("frame.json", r#"{"one": []}"#)).unwrap_err().to_string();
        assert!(e.contains("frame.json") && e.contains("frame index"), "{e}");
        let e = load_clip_masks(&file("scalar.json", "3")).unwrap_err().to_string();
        assert!(e.contains("scalar.json"), "{e}");
        let e = load_pair_masks(Path::new("/nonexistent/masks.json")).unwrap_err().to_string();
        assert!(e.contains("masks.json"), "{e}");
    }
}
