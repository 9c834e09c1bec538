//! The reader and the writer against each other, Python's own pickles and hostile input.

use super::objects::LIVE_INSTS;
use super::*;
use crate::npy::{ArrayData, NdArray};

fn sample() -> Value {
    Value::Dict(vec![
        (
            Value::Str("traj2d".into()),
            Value::Array(NdArray::from_f32(vec![2, 2], vec![1.0, 2.0, 3.5, -4.0]).unwrap()),
        ),
        (Value::Str("num_preserve".into()), Value::Int(40)),
        (Value::Int(7), Value::List(vec![Value::Float(0.25), Value::Bool(true), Value::None])),
        (Value::Str("big".into()), Value::Int(-(1 << 40))),
        (Value::Str("b".into()), Value::Bytes(vec![0, 255])),
        (Value::Str("t".into()), Value::Tuple(vec![Value::Str("é".into())])),
        (
            Value::Str("mask".into()),
            Value::Array(NdArray::new(vec![3], ArrayData::Bool(vec![true, false, true])).unwrap()),
        ),
        (Value::Str("spline".into()), Value::Unknown("scipy.interpolate._cubic.CubicHermiteSpline".into())),
    ])
}

#[test]
fn writer_round_trips_through_reader() {
    let v = sample();
    assert_eq!(from_bytes(&to_bytes(&v)).unwrap(), v);
    assert_eq!(v.get("num_preserve").and_then(Value::as_int), Some(40));
    assert!(v.get_int(7).is_some());
    assert_eq!(v.get("traj2d").and_then(Value::as_array).map(|a| a.shape.clone()), Some(vec![2, 2]));
}

#[test]
fn memoised_container_filled_later_is_seen_complete() {
    // Protocol 2: EMPTY_DICT BINPUT 0, MARK key value SETITEMS, then a list holding the dict
    // twice via BINGET 0.
    let mut p =
        vec![0x80, 2, b']', b'(', b'}', b'q', 0, b'(', 0x8c, 1, b'k', b'K', 5, b'u', b'h', 0, b'e', b'.'];
    let v = from_bytes(&p).unwrap();
    let d = Value::Dict(vec![(Value::Str("k".into()), Value::Int(5))]);
    assert_eq!(v, Value::List(vec![d.clone(), d]));
    p.truncate(10);
    assert!(from_bytes(&p).is_err());
}

#[test]
fn codecs_encode_bytes_and_long1() {
    // Protocol 2 writes bytes as _codecs.encode('\xff\x00', 'latin1').
    let mut p = vec![0x80, 2];
    p.extend_from_slice(b"c_codecs\nencode\n");
    p.extend_from_slice(&[b'X', 4, 0, 0, 0, 0xc3, 0xbf, 0xc2, 0x80]);
    p.extend_from_slice(&[b'X', 6, 0, 0, 0]);
    p.extend_from_slice(b"latin1");
    p.extend_from_slice(&[0x86, b'R', 0x8a, 2, 0x00, 0x80, 0x86, b'.']);
    let v = from_bytes(&p).unwrap();
    assert_eq!(v, Value::Tuple(vec![Value::Bytes(vec![0xff, 0x80]), Value::Int(-32768)]));
}

/// `]( B<64 KiB> q0 h0×1000 e.`: one string memoised once and fetched a thousand times.
fn repeated_memo_gets(shared_list: bool) -> Vec<u8> {
    let mut p = vec![0x80, 2, b']', b'('];
    if shared_list {
        p.push(b']');
    }
    p.push(b'B');
    p.extend_from_slice(&(64u32 << 10).to_le_bytes());
    p.extend(std::iter::repeat_n(7u8, 64 << 10));
    if shared_list {
        p.push(b'a');
    }
    p.extend_from_slice(b"q\x00");
    for _ in 0..1000 {
        p.extend_from_slice(b"h\x00");
    }
    p.extend_from_slice(b"e.");
    p
}

#[test]
fn copies_of_shared_values_are_bounded_by_the_input() {
    // 66 KB of pickle asking for 64 MB of copies of one string: refused while copying.
    let e = from_bytes(&repeated_memo_gets(false)).unwrap_err();
    assert!(e.msg.contains("copied beyond the limit"), "{e}");
    // A shared list is cheap to copy, but each reference expands in the value tree.
    let e = from_bytes(&repeated_memo_gets(true)).unwrap_err();
    assert!(e.msg.contains("expand beyond the limit"), "{e}");
    // Sharing within the budget still works.
    let mut small = vec![0x80, 2, b']', b'(', b'X', 3, 0, 0, 0, b'a', b'b', b'c', b'q', 0];
    small.extend_from_slice(b"h\x00h\x00e.");
    let abc = Value::Str("abc".into());
    assert_eq!(from_bytes(&small).unwrap(), Value::List(vec![abc.clone(), abc.clone(), abc]));
}

#[test]
fn values_shared_with_a_dropped_tuple_stay_whole() {
    // REDUCE copies its argument tuple's items and drops the tuple: the persistent id inside
    // (not memoised, as hand-written and protocol 0 pickles leave it) must keep its value.
    let mut p = b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\n((X\x07\x00\x00\x00storage".to_vec();
    p.extend_from_slice(b"ctorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x02tQ");
    p.extend_from_slice(b"K\x00K\x02\x85K\x01\x85\x89tR.");
    match from_bytes(&p).unwrap() {
        Value::TorchTensor { storage, offset: 0, size, stride } => {
            assert_eq!((size, stride), (vec![2], vec![1]));
            let Value::Persistent(id) = *storage else { panic!("{storage:?}") };
            assert_eq!(id.as_list().map(<[Value]>::len), Some(5));
        }
        v => panic!("{v:?}"),
    }
    // A list held by the memo and dropped from the stack keeps its items.
    let p = b"\x80\x02](K\x01K\x02eq\x000h\x00.";
    assert_eq!(from_bytes(p).unwrap(), Value::List(vec![Value::Int(1), Value::Int(2)]));
}

#[test]
fn reference_cycles_left_behind_are_freed() {
    // An object made its own state (`DUP BUILD`), then popped: a cycle no longer reachable
    // from the stack or the memo; likewise a list appended to itself.
    for p in [&b"\x80\x02cm\nC\n)R2b0N."[..], b"\x80\x02cm\nC\n)R]2aq\x00b0N.", b"\x80\x02cm\nC\n)R2b."] {
        let before = LIVE_INSTS.with(|n| n.get());
        let _ = from_bytes(p);
        assert_eq!(LIVE_INSTS.with(|n| n.get()), before, "{p:?}");
    }
}

#[test]
fn malformed_pickles_are_errors() {
    for p in [
        &b""[..],
        b"\x80\x02",
        b"\x80\x02t.",
        b"\x80\x02(.",
        b"\x80\x02N]N",
        b"\x80\x09N.",
        b"\x80\x02h\x05.",
        b"\x80\x02Ns.",
    ] {
        assert!(from_bytes(p).is_err(), "{p:?}");
    }
}
