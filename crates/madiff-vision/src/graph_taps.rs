//! Intermediate tensors of an ONNX model as extra outputs ("taps"), by editing the model's
//! protobuf in memory: ONNX Runtime returns graph outputs only, so a feature map inside a
//! network (the palm detector's hand-aware map) is exposed by appending its name to the graph's
//! outputs. Only the few protobuf fields involved are read; everything else is copied verbatim.

use crate::{Result, VisionError};
use std::path::Path;

/// ModelProto.graph, GraphProto.node, GraphProto.output, NodeProto.output, NodeProto.name,
/// ValueInfoProto.name.
const MODEL_GRAPH: u64 = 7;
const GRAPH_NODE: u64 = 1;
const GRAPH_OUTPUT: u64 = 12;
const NODE_OUTPUT: u64 = 2;
const NODE_NAME: u64 = 3;
const VALUE_INFO_NAME: u64 = 1;

/// One top-level field of a protobuf message: number, wire type, and its bytes (the payload of
/// a length-delimited field; the whole encoding otherwise).
struct Field<'a> {
    number: u64,
    wire: u8,
    /// The field's encoding, tag included.
    raw: &'a [u8],
    /// For wire type 2: the payload.
    payload: &'a [u8],
}

fn varint(buf: &[u8], pos: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let b = *buf.get(*pos)?;
        *pos += 1;
        v |= ((b & 0x7f) as u64) << shift;
        if b & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

/// The fields of a message, or `None` where the bytes are not a valid encoding.
fn fields(buf: &[u8]) -> Option<Vec<Field<'_>>> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let start = pos;
        let tag = varint(buf, &mut pos)?;
        let (number, wire) = (tag >> 3, (tag & 7) as u8);
        let mut payload: &[u8] = &[];
        match wire {
            0 => {
                varint(buf, &mut pos)?;
            }
            1 => pos = pos.checked_add(8)?,
            2 => {
                let n = usize::try_from(varint(buf, &mut pos)?).ok()?;
                let end = pos.checked_add(n)?;
                payload = buf.get(pos..end)?;
                pos = end;
            }
            5 => pos = pos.checked_add(4)?,
            _ => return None,
        }
        if pos > buf.len() {
            return None;
        }
        out.push(Field { number, wire, raw: &buf[start..pos], payload });
    }
    Some(out)
}

fn strings<'a>(msg: &'a [u8], number: u64) -> Vec<&'a str> {
    fields(msg)
        .unwrap_or_default()
        .into_iter()
        .filter(|f| f.number == number && f.wire == 2)
        .filter_map(|f| std::str::from_utf8(f.payload).ok())
        .collect()
}

fn length_delimited(out: &mut Vec<u8>, number: u64, payload: &[u8]) {
    put_varint(out, (number << 3) | 2);
    put_varint(out, payload.len() as u64);
    out.extend_from_slice(payload);
}

/// `model` (an ONNX file's bytes) with the output of the last node whose name starts with each
/// of `node_prefixes` added to the graph's outputs; returns the new bytes and the tensor names,
/// in the order of the prefixes. `path` names the file in errors.
pub fn expose(model: &[u8], node_prefixes: &[&str], path: &Path) -> Result<(Vec<u8>, Vec<String>)> {
    let bad =
        |m: String| VisionError::Interface { path: path.to_path_buf(), field: "graph".into(), message: m };
    let top = fields(model).ok_or_else(|| bad("not an ONNX protobuf".into()))?;
    let graph = top
        .iter()
        .find(|f| f.number == MODEL_GRAPH && f.wire == 2)
        .ok_or_else(|| bad("the model has no graph".into()))?;
    let nodes = fields(graph.payload).ok_or_else(|| bad("the graph is not a valid protobuf".into()))?;
    let mut names = Vec::with_capacity(node_prefixes.len());
    for prefix in node_prefixes {
        let tensor = nodes
            .iter()
            .filter(|f| f.number == GRAPH_NODE && f.wire == 2)
            .filter(|n| strings(n.payload, NODE_NAME).first().is_some_and(|name| name.starts_with(prefix)))
            .filter_map(|n| strings(n.payload, NODE_OUTPUT).first().map(|s| s.to_string()))
            .next_back()
            .ok_or_else(|| bad(format!("no node whose name starts with {prefix:?}")))?;
        names.push(tensor);
    }
    let mut new_graph = graph.payload.to_vec();
    for name in &names {
        let mut info = Vec::new();
        length_delimited(&mut info, VALUE_INFO_NAME, name.as_bytes());
        length_delimited(&mut new_graph, GRAPH_OUTPUT, &info);
    }
    let mut out = Vec::with_capacity(model.len() + 64);
    for f in &top {
        if f.number == MODEL_GRAPH && f.wire == 2 {
            length_delimited(&mut out, MODEL_GRAPH, &new_graph);
        } else {
            out.extend_from_slice(f.raw);
        }
    }
    Ok((out, names))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(name: &str, output: &str) -> Vec<u8> {
        let mut n = Vec::new();
        length_delimited(&mut n, 1, b"x"); // input
        length_delimited(&mut n, NODE_OUTPUT, output.as_bytes());
        length_delimited(&mut n, NODE_NAME, name.as_bytes());
        n
    }

    fn model(nodes: &[Vec<u8>]) -> Vec<u8> {
        let mut g = Vec::new();
        for n in nodes {
            length_delimited(&mut g, GRAPH_NODE, n);
        }
        let mut out_info = Vec::new();
        length_delimited(&mut out_info, VALUE_INFO_NAME, b"y");
        length_delimited(&mut g, GRAPH_OUTPUT, &out_info);
        let mut m = Vec::new();
        put_varint(&mut m, 1 << 3); // ir_version
        put_varint(&mut m, 8);
        length_delimited(&mut m, MODEL_GRAPH, &g);
        length_delimited(&mut m, 8, b"\x0a\x00\x10\x0d"); // opset_import, copied verbatim
        m
    }

    #[test]
    fn the_last_matching_node_s_output_joins_the_graph_outputs() {
        let m = model(&[node("net/prelu_3/Relu", "t1"), node("net/prelu_3/add", "t2"), node("head", "y")]);
        let (out, names) = expose(&m, &["net/prelu_3/"], Path::new("m.onnx")).unwrap();
        assert_eq!(names, ["t2"]);
        let top = fields(&out).unwrap();
        assert_eq!(top.len(), 3);
        assert_eq!(top[0].raw, &m[..2]);
        assert_eq!(top[2].payload, b"\x0a\x00\x10\x0d");
        let graph = fields(top[1].payload).unwrap();
        let outputs: Vec<Vec<&str>> = graph
            .iter()
            .filter(|f| f.number == GRAPH_OUTPUT)
            .map(|f| strings(f.payload, VALUE_INFO_NAME))
            .collect();
        assert_eq!(outputs, vec![vec!["y"], vec!["t2"]]);
        assert_eq!(graph.iter().filter(|f| f.number == GRAPH_NODE).count(), 3);
    }

    #[test]
    fn unknown_nodes_and_broken_files_are_named() {
        let m = model(&[node("a", "t")]);
        let e = expose(&m, &["zzz"], Path::new("m.onnx")).unwrap_err().to_string();
        assert!(e.contains("zzz") && e.contains("m.onnx"), "{e}");
        assert!(expose(b"\x0a\xff\xff", &["a"], Path::new("m.onnx")).is_err());
        assert!(expose(&m[..m.len() - 3], &["a"], Path::new("m.onnx")).is_err());
    }
}
