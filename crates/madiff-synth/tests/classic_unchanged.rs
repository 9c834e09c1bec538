//! The classic world (the default) is the same as before the egocentric world existed: its
//! ground truth matches a recorded hash, and its frames and manifest equal those of a config
//! that names the classic world explicitly.

use madiff_synth::{generate, write_dataset, SynthConfig, WorldPreset};

/// FNV-1a, 64 bit.
fn fnv(bytes: &[u8], mut h: u64) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

const FNV0: u64 = 0xcbf2_9ce4_8422_2325;

fn cfg() -> SynthConfig {
    SynthConfig { clips: 6, seed: 11, width: 96, height: 64, frames: 16, ..Default::default() }
}

/// Hash of the ground truth rounded to 1e-4 px / 1e-6 m (so it does not depend on the last bit
/// of a platform's `sin`), and of the raw frames.
fn hashes(c: &SynthConfig) -> (u64, u64) {
    let set = generate(c).unwrap();
    let (mut gt, mut px) = (FNV0, FNV0);
    for clip in &set {
        let mut s = format!("{} {:?} {:?} ", clip.id, clip.hand, clip.verb);
        for (l, k) in clip.hands_local.iter().zip(&clip.hands_canvas) {
            s += &format!("{:.4},{:.4},{:.4},{:.4};", l[0], l[1], k[0], k[1]);
        }
        for p in &clip.palm_plane {
            s += &format!("{:.6},{:.6};", p[0], p[1]);
        }
        for a in &clip.affordance {
            s += &format!("{:.6},{:.6};", a[0], a[1]);
        }
        gt = fnv(s.as_bytes(), gt);
        for f in &clip.frames {
            px = fnv(f.as_raw(), px);
        }
    }
    (gt, px)
}

/// The ground-truth hash of [`cfg`] before the egocentric world existed.
const CLASSIC_GROUND_TRUTH: u64 = 0x7859_8671_0184_e303;
fn manifest_bytes(c: &SynthConfig) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), c).unwrap();
    std::fs::read(dir.path().join("synth_manifest.json")).unwrap()
}

#[test]
fn classic_ground_truth_matches_the_recorded_hash() {
    assert_eq!(hashes(&cfg()).0, CLASSIC_GROUND_TRUTH);
}

#[test]
fn default_equals_the_explicitly_classic_world() {
    let explicit = cfg().with_world(WorldPreset::Egocentric).with_world(WorldPreset::Classic);
    assert_eq!(explicit.world(), WorldPreset::Classic);
    assert_eq!(SynthConfig::default().world(), WorldPreset::Classic);
    assert_eq!(hashes(&cfg()), hashes(&explicit));
    let (a, b) = (manifest_bytes(&cfg()), manifest_bytes(&explicit));
    assert_eq!(a, b);
    let json: serde_json::Value = serde_json::from_slice(&a).unwrap();
    for key in ["world", "ego", "low_texture"] {
        assert!(json.get(key).is_none(), "classic manifest has {key}");
    }
    for clip in json["clips"].as_array().unwrap() {
        let mut keys: Vec<&str> = clip.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            ["affordance", "hand", "hands_canvas", "hands_local", "id", "n_frames", "split", "verb"]
        );
    }
    // The config itself serialises as before (no `ego` field).
    assert!(!serde_json::to_string(&cfg()).unwrap().contains("ego"));
}
