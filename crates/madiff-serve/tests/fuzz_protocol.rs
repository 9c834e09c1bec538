//! Seeded, bounded mutation fuzzing of the readers of outside bytes in the service: the stream
//! protocol's frame message ([`decode_frame`]) and the `POST /v1/predict` body (parsed, then run
//! through [`predict`] on a tiny model). Every case must give a value or an error that names its
//! field, never a panic. The crashers found are kept below as regression cases.
//!
//! `MADIFF_FUZZ_CASES` multiplies the number of cases (default 1); `MADIFF_FUZZ_SEED` picks
//! another seed.

mod support;

use madiff_serve::predict::{encode_base64, predict, PredictRequest};
use madiff_serve::protocol::{decode_frame, encode_frame_with_features, parse_json, ClientHand, FrameHeader};
use madiff_serve::Limits;

/// xorshift64*: a small, seeded source of bytes.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn seed() -> u64 {
    std::env::var("MADIFF_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x5eed_3141)
}

fn scale() -> usize {
    std::env::var("MADIFF_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(1)
}

/// Byte strings worth splicing into JSON and binary headers.
const TOKENS: &[&[u8]] = &[
    b"-1",
    b"1e999",
    b"-1e999",
    b"18446744073709551615",
    b"18446744073709551616",
    b"3074457345618258603",
    b"null",
    b"[]",
    b"{}",
    b"\"\"",
    b"[[[[[[[[[[[[[[[[",
    b"\"\\ud800\"",
    b"0.0",
    b"true",
    b",",
    b":",
    b"\xff\xfe",
    b"\"features\":[4294967296,7,12]",
    b"\"hands\":[]",
    b"\"frame\":0",
    b"\"stride\":",
    b"\"every\":",
    b"\"samples\":",
    b"\"position\":[1e38,1e38]",
    b"\"bbox\":[0,0,0,0]",
    b"\"side\":\"left\"",
    b"\"id\":4294967295",
];

/// One mutation of `input`.
fn mutate(rng: &mut Rng, input: &[u8]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(v.len() + 1);
        match rng.below(8) {
            0 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] ^= 1 << rng.below(8);
            }
            1 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] = [0u8, 0xff, 0x7f, 0x80, b'"', b'{', b'9'][rng.below(7)];
            }
            2 => {
                let t = TOKENS[rng.below(TOKENS.len())];
                v.splice(at..at, t.iter().copied());
            }
            3 if !v.is_empty() => {
                let end = (at + 1 + rng.below(16)).min(v.len());
                v.drain(at.min(end)..end);
            }
            4 => v.truncate(at),
            5 if v.len() >= 4 => {
                // The frame message's header length.
                let n =
                    [0u32, 1, v.len() as u32, v.len() as u32 - 3, u32::MAX, rng.next() as u32][rng.below(6)];
                v[..4].copy_from_slice(&n.to_le_bytes());
            }
            6 => {
                let n = rng.below(24);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                v.splice(at..at, bytes);
            }
            _ if v.len() > 8 => {
                // A chunk of itself somewhere else.
                let from = rng.below(v.len() - 4);
                let chunk = v[from..(from + 1 + rng.below(32)).min(v.len())].to_vec();
                let at = rng.below(v.len());
                v.splice(at..at, chunk);
            }
            _ => v.push(rng.next() as u8),
        }
    }
    v
}

fn png(w: u32, h: u32, seed: u8) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8 ^ seed, (y * 13) as u8, seed]));
    madiff_serve::client::encode_image(&img, madiff_serve::client::Encoding::Png).unwrap()
}

fn hands() -> Vec<ClientHand> {
    vec![ClientHand {
        id: 3,
        position: [5.0, 4.0],
        side: Some("left".into()),
        bbox: Some([1.0, 1.0, 9.0, 8.0]),
    }]
}

/// Checks what [`decode_frame`] made of `msg`.
fn check_frame(msg: &[u8]) {
    match decode_frame(msg) {
        Ok(p) => {
            assert!(!p.image.is_empty() && msg.ends_with(p.image));
            match (&p.features, p.header.features) {
                (Some(f), Some(shape)) => {
                    assert_eq!(f.len(), shape[0] * 84);
                    assert!(f.iter().all(|v| v.is_finite()));
                }
                (None, None) => {}
                other => panic!("features and their shape disagree: {other:?}"),
            }
            // What was read re-encodes to a message that reads the same.
            let again = encode_frame_with_features(&p.header, p.features.as_deref().unwrap_or(&[]), p.image);
            let q = decode_frame(&again).unwrap();
            assert_eq!((q.header, q.features, q.image), (p.header, p.features, p.image));
        }
        Err((field, message)) => {
            assert!(["header", "features", "image"].contains(&field.as_str()), "{field}: {message}");
            assert!(!message.is_empty());
        }
    }
}

#[test]
fn frame_messages_never_panic_and_errors_name_their_part() {
    let image = png(8, 6, 1);
    let map: Vec<f32> = (0..84).map(|i| i as f32 * 0.25).collect();
    let corpus: Vec<Vec<u8>> = vec![
        encode_frame_with_features(
            &FrameHeader { frame: 0, timestamp: 0.5, hands: None, features: None },
            &[],
            &image,
        ),
        encode_frame_with_features(
            &FrameHeader { frame: 7, timestamp: 0.0, hands: Some(hands()), features: None },
            &[],
            &image,
        ),
        encode_frame_with_features(
            &FrameHeader { frame: 9, timestamp: 1.0, hands: None, features: Some([1, 7, 12]) },
            &map,
            b"\xff\xd8jpeg",
        ),
        vec![],
        vec![0, 0, 0, 0],
    ];
    // Regression cases: a header length of u32::MAX, a map shape whose byte count overflows,
    // and a header announcing a map with nothing after it.
    let mut regressions = vec![vec![0xff, 0xff, 0xff, 0xff, b'{'], {
        let h = br#"{"frame":1,"features":[4611686018427387904,7,12]}"#;
        let mut m = (h.len() as u32).to_le_bytes().to_vec();
        m.extend_from_slice(h);
        m.extend_from_slice(b"png");
        m
    }];
    regressions.push({
        let h = br#"{"frame":1,"features":[2,7,12]}"#;
        let mut m = (h.len() as u32).to_le_bytes().to_vec();
        m.extend_from_slice(h);
        m
    });
    for r in &regressions {
        check_frame(r);
    }
    let mut rng = Rng(seed());
    let cases = 20_000 * scale();
    let mut ok = 0;
    for i in 0..cases {
        let base = &corpus[i % corpus.len()];
        let msg = mutate(&mut rng, base);
        ok += decode_frame(&msg).is_ok() as usize;
        check_frame(&msg);
    }
    // The mutations keep some messages readable: the fuzzing reaches past the header.
    assert!(ok > cases / 100, "{ok} of {cases} readable");
    println!("frame messages: {cases} cases, {ok} read");
}

/// What a predict body may be refused for.
fn known_field(field: &str) -> bool {
    let root = field.split(['.', '[']).next().unwrap_or("");
    [
        "body", "frames", "clip", "options", "forecast", "request", "stride", "every", "samples", "scratch",
        "hands",
    ]
    .contains(&root)
        || !root.is_empty() && field.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

#[test]
fn predict_bodies_never_panic_and_errors_name_their_field() {
    let shared = support::shared(2);
    let limits = Limits { max_predict_frames: 12, ..Default::default() };
    let scratch = std::env::temp_dir().join(format!("madiff-serve-fuzz-{}", std::process::id()));
    let frame = |i: u8| serde_json::json!({"image": encode_base64(&png(24, 14, i)), "hands": [{"id": 1, "position": [3.0 + i as f32, 5.0]}]});
    let frames: Vec<_> = (0..7).map(frame).collect();
    let corpus: Vec<Vec<u8>> = [
        serde_json::json!({"options": {"samples": 2}, "frames": frames}),
        serde_json::json!({"options": {"samples": 1, "stride": 1, "seed": 3}, "frames": frames[..3]}),
        serde_json::json!({"clip": {"frame_size": [96, 54], "waypoints": vec![[1.0, 2.0]; 7], "side": "left"}}),
        serde_json::json!({"clip": {"frame_size": [96, 54], "waypoints": vec![[1.0, 2.0]; 7],
            "to_previous": vec![[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]; 7]}}),
    ]
    .iter()
    .map(|v| serde_json::to_vec(v).unwrap())
    .collect();
    let run = |body: &[u8]| -> bool {
        let req: PredictRequest = match parse_json(body) {
            Ok(r) => r,
            Err((field, m)) => {
                assert!(!field.is_empty() && !m.is_empty());
                return false;
            }
        };
        match predict(&shared, req, &limits, scratch.join("case"), &|| false) {
            Ok(a) => {
                for h in &a.hands {
                    assert!(h.samples.iter().flatten().flatten().all(|v| v.is_finite()));
                }
            }
            Err(e) => assert!(known_field(&e.field), "{}: {}", e.field, e.message),
        }
        true
    };
    // Found by this fuzzer: an empty key (`{"": 1}`) was refused naming the field "".
    let (field, _) = parse_json::<PredictRequest>(br#"{"": 1}"#).unwrap_err();
    assert_eq!(field, "body");
    // Regression cases: a stride whose window span overflows (it wraps to a short span, and the
    // window would read frames before the first), and a keyframe interval past any ring.
    for body in [
        serde_json::json!({"options": {"stride": 3074457345618258603u64}, "frames": frames}),
        serde_json::json!({"options": {"stride": 18446744073709551615u64}, "frames": frames}),
        serde_json::json!({"options": {"every": 18446744073709551615u64}, "frames": frames}),
    ] {
        let req: PredictRequest = serde_json::from_value(body).unwrap();
        let e = predict(&shared, req, &limits, scratch.join("case"), &|| false).unwrap_err();
        assert!(e.field.starts_with("options.") || e.field == "stride" || e.field == "every", "{e:?}");
    }
    let mut rng = Rng(seed() ^ 0xb0d1);
    let cases = 1_500 * scale();
    let mut ran = 0;
    for i in 0..cases {
        let body = mutate(&mut rng, &corpus[i % corpus.len()]);
        ran += run(&body) as usize;
    }
    let _ = std::fs::remove_dir_all(&scratch);
    assert!(ran > cases / 50, "only {ran} of {cases} bodies parsed: the fuzzing stops at the JSON");
    println!("predict bodies: {cases} cases, {ran} run through predict");
}
