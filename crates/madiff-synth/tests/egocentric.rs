//! The egocentric world, one switch at a time, against exact ground truth: each property
//! changes what it should (and what the clip records), measured from the generated poses,
//! palm tracks, objects and pixels.

use madiff_synth::camera::project;
use madiff_synth::ego::{
    yaw_pitch, Candidates, Enter, GazeLead, Glance, Occluder, Pause, Retarget, Speed, Walk,
};
use madiff_synth::objects::Marker;
use madiff_synth::{generate, write_dataset, EgoBehaviour, SynthClip, SynthConfig, WorldPreset};

const W: u32 = 160;
const H: u32 = 90;

fn cfg(ego: EgoBehaviour, clips: usize, seed: u64, frames: usize) -> SynthConfig {
    SynthConfig { clips, seed, width: W, height: H, frames, ego: Some(ego), ..Default::default() }
}

fn run(ego: EgoBehaviour, clips: usize, seed: u64, frames: usize) -> Vec<SynthClip> {
    generate(&cfg(ego, clips, seed, frames)).unwrap()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

#[test]
fn every_property_off_renders_the_classic_clips() {
    let classic = generate(&SynthConfig { ego: None, ..cfg(EgoBehaviour::none(), 4, 3, 12) }).unwrap();
    let none = run(EgoBehaviour::none(), 4, 3, 12);
    for (a, b) in classic.iter().zip(&none) {
        assert_eq!(a.id, b.id);
        assert_eq!(a.hands_local, b.hands_local);
        assert_eq!(a.poses, b.poses);
        assert!(a.frames.iter().zip(&b.frames).all(|(f, g)| f.as_raw() == g.as_raw()));
        assert!(a.visible.is_none() && a.ego.is_none());
        assert_eq!(b.visible.as_ref().map(Vec::len), Some(12));
    }
}

#[test]
fn look_alike_candidates_carry_no_marker_and_the_target_is_any_of_them() {
    let plain = run(EgoBehaviour::none(), 24, 5, 8);
    let ego =
        EgoBehaviour { candidates: Some(Candidates { count: 3, size_jitter: 0.1 }), ..EgoBehaviour::none() };
    let set = run(ego, 24, 5, 8);
    let mut moved = 0;
    for (c, p) in set.iter().zip(&plain) {
        assert_eq!(p.objects[0].marker, Marker::TargetRing);
        let truth = c.ego.as_ref().unwrap();
        assert!(truth.candidates.len() >= 2 && truth.candidates.contains(&0), "{}", c.id);
        assert!(c.objects.iter().all(|o| o.marker != Marker::TargetRing), "{}: a ring is drawn", c.id);
        let t = &c.objects[0];
        assert_eq!(t.marker, Marker::None);
        let twins = c.objects[1..]
            .iter()
            .filter(|o| o.shape.family() == t.shape.family() && o.colour == t.colour && o.marker == t.marker)
            .count();
        assert!(twins >= 1, "{}: the target looks unlike every distractor", c.id);
        for &i in &truth.candidates {
            let r = c.objects[i].shape.bounding_radius() / t.shape.bounding_radius();
            assert!(r > 0.25 && r < 1.0 / 0.25, "{}: candidate {i} size ratio {r}", c.id);
        }
        // The same objects lie where they lay without the switch, only the target may differ.
        let mut a: Vec<[f64; 2]> = c.objects.iter().map(|o| o.centre).collect();
        let mut b: Vec<[f64; 2]> = p.objects.iter().map(|o| o.centre).collect();
        a.sort_by(|x, y| x.partial_cmp(y).unwrap());
        b.sort_by(|x, y| x.partial_cmp(y).unwrap());
        assert_eq!(a, b);
        if c.target_plane != p.target_plane {
            moved += 1;
        }
    }
    println!("target is not the classic target in {moved}/{} clips", set.len());
    assert!(moved > 0 && moved < set.len(), "the target is never (or always) another candidate: {moved}");
}

/// First frame whose yaw or pitch differs between two runs of the same clip.
fn first_change(a: &SynthClip, b: &SynthClip) -> Option<usize> {
    a.poses.iter().zip(&b.poses).position(|(p, q)| {
        let (x, y) = (yaw_pitch(p), yaw_pitch(q));
        (x.0 - y.0).abs() + (x.1 - y.1).abs() > 1e-12
    })
}

#[test]
fn the_head_turns_toward_the_target_leading_the_hand_by_the_lead() {
    let fps = 30.0;
    let lead = 0.6;
    let ego = EgoBehaviour {
        gaze: Some(GazeLead { lead_s: [lead, lead], fraction: [0.5, 0.5], turn_s: 0.4 }),
        ..EgoBehaviour::none()
    };
    let base = run(EgoBehaviour::none(), 10, 8, 90);
    let set = run(ego, 10, 8, 90);
    let mut checked = 0;
    for (c, b) in set.iter().zip(&base) {
        let g = c.ego.as_ref().unwrap().gaze.unwrap();
        let hand_onset = c.ego.as_ref().unwrap().hand_onset_s;
        assert!((hand_onset - g.onset_s - lead).abs() < 1e-12, "{}: recorded lead", c.id);
        // The turn starts at the first frame after its onset, measured from the poses.
        let f = first_change(c, b).expect("the head never turns");
        assert_eq!(f, (g.onset_s * fps).floor() as usize + 1, "{}", c.id);
        let measured_lead = hand_onset - f as f64 / fps;
        assert!((measured_lead - lead).abs() <= 1.0 / fps + 1e-9, "{}: lead {measured_lead}", c.id);
        // The hand has not moved before its onset (only its few-mm tremor).
        let p0 = c.palm_plane[0];
        for (i, p) in c.palm_plane.iter().enumerate() {
            if (i as f64) / fps < hand_onset {
                assert!(dist(*p, p0) < 0.035, "{}: the hand moves at frame {i} before its onset", c.id);
            }
        }
        // After the turn the camera has turned half-way toward the target.
        let end = ((g.onset_s + 0.4) * fps).ceil() as usize + 1;
        let (yc, _) = yaw_pitch(&c.poses[end]);
        let (yb, _) = yaw_pitch(&b.poses[end]);
        let eye = b.poses[f].centre;
        let (dx, dy) = (c.target_plane[0] - eye[0], c.target_plane[1] - eye[1]);
        let want = wrap((-dx).atan2(dy) - yaw_pitch(&b.poses[f]).0);
        if want.abs() > 3f64.to_radians() {
            let got = wrap(yc - yb);
            assert!(got * want > 0.0, "{}: turned {got} for {want}", c.id);
            assert!(
                (got.abs() - 0.5 * want.abs()).abs() < 0.15 * want.abs() + 2.5f64.to_radians(),
                "{}: turned {} deg, half of {} deg expected",
                c.id,
                got.to_degrees(),
                want.to_degrees()
            );
            checked += 1;
        }
    }
    assert!(checked >= 3, "only {checked} clips with a measurable turn");
}

#[test]
fn a_glance_turns_toward_another_object_and_back() {
    let fps = 30.0;
    let ego = EgoBehaviour {
        glance: Some(Glance { probability: 1.0, dwell_s: [0.3, 0.3], fraction: 0.5, turn_s: 0.2 }),
        ..EgoBehaviour::none()
    };
    let base = run(EgoBehaviour::none(), 8, 9, 60);
    let set = run(ego, 8, 9, 60);
    let mut checked = 0;
    for (c, b) in set.iter().zip(&base) {
        let gl = c.ego.as_ref().unwrap().glance.unwrap();
        assert_ne!(gl.object, 0, "glancing at the target");
        assert_eq!(c.objects[gl.object].centre, gl.object_plane);
        let f = first_change(c, b).unwrap();
        assert_eq!(f, (gl.onset_s * fps).floor() as usize + 1);
        // Back exactly where the head would have been once the glance is over.
        let over = ((gl.onset_s + 0.7) * fps).ceil() as usize + 1;
        for i in over..c.poses.len() {
            assert_eq!(yaw_pitch(&c.poses[i]), yaw_pitch(&b.poses[i]), "{}: frame {i}", c.id);
        }
        let mid = ((gl.onset_s + 0.35) * fps).round() as usize;
        let eye = b.poses[f].centre;
        let (dx, dy) = (gl.object_plane[0] - eye[0], gl.object_plane[1] - eye[1]);
        let want = wrap((-dx).atan2(dy) - yaw_pitch(&b.poses[f]).0);
        if want.abs() > 4f64.to_radians() {
            let got = wrap(yaw_pitch(&c.poses[mid]).0 - yaw_pitch(&b.poses[mid]).0);
            assert!(got * want > 0.0, "{}: glance turned {got} for {want}", c.id);
            checked += 1;
        }
    }
    assert!(checked >= 2);
}

#[test]
fn walking_translates_the_head_at_its_speed() {
    let ego =
        EgoBehaviour { walk: Some(Walk { probability: 1.0, speed_mps: [0.1, 0.2] }), ..EgoBehaviour::none() };
    let base = run(EgoBehaviour::none(), 4, 2, 20);
    for (c, b) in run(ego, 4, 2, 20).iter().zip(&base) {
        let v = c.ego.as_ref().unwrap().walk_mps.unwrap();
        let speed = v[0].hypot(v[1]);
        assert!((0.1..=0.2).contains(&speed));
        for (i, (p, q)) in c.poses.iter().zip(&b.poses).enumerate() {
            let t = i as f64 / 30.0;
            assert!((p.centre[0] - q.centre[0] - v[0] * t).abs() < 1e-12);
            assert!((p.centre[1] - q.centre[1] - v[1] * t).abs() < 1e-12);
            assert_eq!(p.centre[2], q.centre[2]);
        }
    }
}

#[test]
fn a_switched_reach_heads_for_the_first_target_and_ends_at_the_second() {
    let ego = EgoBehaviour {
        retarget: Some(Retarget { probability: 1.0, switch_at: [0.6, 0.6] }),
        two_hands: Some(0.0),
        ..EgoBehaviour::none()
    };
    let set = run(ego, 16, 4, 40);
    let mut switched = 0;
    for c in &set {
        let Some(first) = c.ego.as_ref().unwrap().first_target else { continue };
        switched += 1;
        // The ground truth is the final target.
        assert_eq!(c.target_plane, c.objects[0].centre);
        assert_ne!(first, c.target_plane);
        let k = c.intrinsics;
        let t = project(&c.poses[0], &k, [c.target_plane[0], c.target_plane[1], 0.0]).unwrap();
        let a = c.affordance[0];
        assert!((a[0] * W as f64 - t[0]).hypot(a[1] * H as f64 - t[1]) < 6.0, "{}: contact off target", c.id);
        // Early on the hand heads for the first target.
        let s = c.palm_plane[0];
        let early = c.palm_plane.iter().find(|p| dist(**p, s) > 0.4 * dist(first, s)).unwrap();
        let d = [early[0] - s[0], early[1] - s[1]];
        let cos = |q: [f64; 2]| {
            let e = [q[0] - s[0], q[1] - s[1]];
            (d[0] * e[0] + d[1] * e[1]) / (d[0].hypot(d[1]) * e[0].hypot(e[1]))
        };
        assert!(cos(first) > cos(c.target_plane), "{}: the path does not head for the first target", c.id);
        // It reaches the final target.
        let closest = c.palm_plane.iter().map(|p| dist(*p, c.target_plane)).fold(f64::MAX, f64::min);
        assert!(closest < c.objects[0].shape.bounding_radius() + 0.03, "{}: ends {closest} m away", c.id);
    }
    assert!(switched >= 10, "only {switched} of 16 reaches switched");
}

/// The test's own ray–cylinder test: does the segment from `eye` to `p` pass through the
/// standing cylinder (side or top)?
fn blocked(eye: [f64; 3], p: [f64; 3], base: [f64; 2], r: f64, h: f64) -> bool {
    let steps = 4000;
    (1..steps).any(|i| {
        let s = i as f64 / steps as f64;
        let q = [eye[0] + (p[0] - eye[0]) * s, eye[1] + (p[1] - eye[1]) * s, eye[2] + (p[2] - eye[2]) * s];
        q[2] >= 0.0 && q[2] <= h && (q[0] - base[0]).hypot(q[1] - base[1]) <= r
    })
}

#[test]
fn visibility_is_false_exactly_where_the_occluder_covers_the_hand_point() {
    let ego = EgoBehaviour {
        occluder: Some(Occluder { probability: 1.0, height_m: [0.15, 0.22], radius_m: [0.03, 0.04] }),
        two_hands: Some(0.0),
        ..EgoBehaviour::none()
    };
    let set = run(ego, 10, 6, 40);
    let (mut with, mut hidden_frames, mut pixels) = (0, 0, 0);
    for c in &set {
        let truth = c.ego.as_ref().unwrap();
        let vis = c.visible.as_ref().unwrap();
        let Some(o) = truth.occluder else {
            assert!(truth.occluded.iter().all(|h| !h));
            continue;
        };
        with += 1;
        for (i, pose) in c.poses.iter().enumerate() {
            let p = c.palm_plane[i];
            let l = c.hands_local[i];
            let inside = l[0] >= 0.0 && l[1] >= 0.0 && l[0] <= (W - 1) as f64 && l[1] <= (H - 1) as f64;
            let hid = blocked(pose.centre, [p[0], p[1], 0.0], o.base, o.radius, o.height);
            // A grazing ray may fall between the sampled steps: only demand agreement where
            // the sampled test is clear-cut (a margin of 1 mm on the radius).
            let sure = blocked(pose.centre, [p[0], p[1], 0.0], o.base, o.radius - 0.001, o.height - 0.001)
                == blocked(pose.centre, [p[0], p[1], 0.0], o.base, o.radius + 0.001, o.height + 0.001);
            if sure {
                assert_eq!(vis[i], inside && !hid, "{} frame {i}", c.id);
                assert_eq!(truth.occluded[i], inside && hid, "{} frame {i}", c.id);
            }
            if truth.occluded[i] {
                hidden_frames += 1;
                // The pixel under the point shows the occluder's colour (shaded).
                let (x, y) = (l[0].round() as u32, l[1].round() as u32);
                let px = c.frames[i].get_pixel(x.min(W - 1), y.min(H - 1)).0;
                let (cx, cy) = (x as f64, y as f64);
                let k = c.intrinsics;
                let ray = madiff_synth::camera::backproject_to_plane(pose, &k, [cx, cy]).unwrap();
                if blocked(pose.centre, [ray[0], ray[1], 0.0], o.base, o.radius - 0.002, o.height - 0.002) {
                    let s = (px[0] as f64 + px[1] as f64 + px[2] as f64)
                        / (o.colour[0] + o.colour[1] + o.colour[2]) as f64;
                    for ch in 0..3 {
                        let want = (o.colour[ch] as f64 * s).min(255.0);
                        assert!(
                            (px[ch] as f64 - want).abs() < 3.0,
                            "{} frame {i}: {px:?} vs {:?}",
                            c.id,
                            o.colour
                        );
                    }
                    pixels += 1;
                }
            }
        }
    }
    println!("{with} clips with an occluder, {hidden_frames} hidden frames, {pixels} pixels checked");
    assert!(with >= 5 && hidden_frames >= 5 && pixels >= 3);
}

#[test]
fn entering_hands_start_below_the_border_and_come_into_view() {
    let ego =
        EgoBehaviour { enter: Some(Enter { probability: 1.0, below: [0.1, 0.2] }), ..EgoBehaviour::none() };
    let set = run(ego, 8, 3, 40);
    let mut entered = 0;
    for c in &set {
        let truth = c.ego.as_ref().unwrap();
        let vis = c.visible.as_ref().unwrap();
        if !truth.entered {
            continue;
        }
        entered += 1;
        let y0 = c.hands_local[0][1];
        assert!(y0 > 1.1 * H as f64 - 4.0 && y0 < 1.2 * H as f64 + 4.0, "{}: starts at y = {y0}", c.id);
        assert!(!vis[0]);
        assert!(vis.iter().any(|&v| v), "{}: the hand never comes into view", c.id);
    }
    assert!(entered >= 6);
}

#[test]
fn the_two_hands_share_is_the_configured_one() {
    let all = run(EgoBehaviour { two_hands: Some(1.0), ..EgoBehaviour::none() }, 6, 1, 6);
    assert!(all.iter().all(|c| c.ego.as_ref().unwrap().second_hand));
    let none = run(EgoBehaviour { two_hands: Some(0.0), ..EgoBehaviour::none() }, 6, 1, 6);
    assert!(none.iter().all(|c| !c.ego.as_ref().unwrap().second_hand));
}

#[test]
fn slower_reaches_and_pauses_arrive_later() {
    let fps = 30.0;
    let arrive = |c: &SynthClip| {
        let g = c.objects[0].centre;
        c.palm_plane.iter().position(|p| dist(*p, g) < 0.04).unwrap_or(usize::MAX) as f64 / fps
    };
    let base = run(EgoBehaviour { two_hands: Some(0.0), ..EgoBehaviour::none() }, 8, 12, 60);
    let slow = run(
        EgoBehaviour {
            speed: Some(Speed { time_factor: [1.3, 1.3] }),
            two_hands: Some(0.0),
            ..EgoBehaviour::none()
        },
        8,
        12,
        60,
    );
    let paused = run(
        EgoBehaviour {
            pause: Some(Pause { probability: 1.0, hold_s: [0.25, 0.25], ramp_s: 0.08 }),
            two_hands: Some(0.0),
            ..EgoBehaviour::none()
        },
        8,
        12,
        60,
    );
    let (mut later_slow, mut later_pause) = (0, 0);
    for ((b, s), p) in base.iter().zip(&slow).zip(&paused) {
        assert_eq!(s.ego.as_ref().unwrap().hand_onset_s, b.ego.as_ref().unwrap().hand_onset_s);
        let f = s.ego.as_ref().unwrap().time_factor;
        assert!(f <= 1.3 + 1e-12 && f > 0.2);
        if arrive(s) > arrive(b) {
            later_slow += 1;
        }
        if let Some([_, delay]) = p.ego.as_ref().unwrap().pause {
            assert!((delay - 0.33).abs() < 1e-12);
            if arrive(p) > arrive(b) {
                later_pause += 1;
            }
        }
    }
    assert!(later_slow >= 6, "slower reaches arrive later in only {later_slow}/8 clips");
    assert!(later_pause >= 6, "paused reaches arrive later in only {later_pause}/8 clips");
}

#[test]
fn the_egocentric_world_is_deterministic_and_its_manifest_records_it() {
    let c = SynthConfig { clips: 4, seed: 2, width: 96, height: 64, frames: 12, ..Default::default() }
        .with_world(WorldPreset::Egocentric);
    assert_eq!(c.world(), WorldPreset::Egocentric);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write_dataset(a.path(), &c).unwrap();
    write_dataset(b.path(), &c).unwrap();
    let read = |d: &std::path::Path| std::fs::read(d.join("synth_manifest.json")).unwrap();
    assert_eq!(read(a.path()), read(b.path()));
    let json: serde_json::Value = serde_json::from_slice(&read(a.path())).unwrap();
    assert_eq!(json["world"], "egocentric");
    assert_eq!(json["ego"]["gaze"]["lead_s"], serde_json::json!([0.5, 1.0]));
    for clip in json["clips"].as_array().unwrap() {
        assert_eq!(clip["visible"].as_array().unwrap().len(), 12);
        assert!(clip["ego"]["hand_onset_s"].is_number());
        assert!(clip["objects"].as_array().unwrap().len() >= 3);
    }
    let m = madiff_data::adapters::read_manifest(&a.path().join("synth_manifest.json")).unwrap();
    assert_eq!(m.clips.len(), 4);
    let back = madiff_synth::Manifest::read(&a.path().join("synth_manifest.json")).unwrap();
    assert_eq!(back.ego, c.ego);
    // Out-of-range switches are refused, naming the field.
    let mut bad = c.clone();
    bad.ego.as_mut().unwrap().pause.as_mut().unwrap().probability = 1.5;
    assert!(bad.validate().unwrap_err().to_string().contains("ego.pause.probability"));
    assert!(write_dataset(a.path(), &bad).is_err());
}
