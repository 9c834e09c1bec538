#!/usr/bin/env python3
"""Write tiny datasets in the exact on-disk formats of EgoPAT3D-DT, H2O-PT, EK100, EK55, EGTEA,
the synthetic world and the user layout into crates/madiff-data/tests/fixtures/.

Needs python3 and numpy only. Pickles are real pickles holding numpy arrays, written with
Python's own pickle module at several protocols; the OCT labels contain an object of a class
named scipy.interpolate._cubic.CubicHermiteSpline (scipy is not needed: a stand-in class with that
module path and a __reduce__ is pickled, so the file holds the same GLOBAL + REDUCE a real spline
gives a reader that does not model it). Deterministic: running it twice gives identical bytes.

Usage: python3 scripts/make_data_fixtures.py [OUT_DIR]
"""

import json
import os
import pickle
import shutil
import struct
import sys
import types
import zlib

import numpy as np

OUT = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "..", "crates", "madiff-data", "tests", "fixtures")


# --- a stand-in for scipy's spline class, pickled under scipy's class path -------------------
def _install_fake_scipy():
    names = ["scipy", "scipy.interpolate", "scipy.interpolate._cubic"]
    for n in names:
        sys.modules.setdefault(n, types.ModuleType(n))

    class CubicHermiteSpline:
        def __init__(self, x, y):
            self.x, self.y = x, y

        def __reduce__(self):
            return (CubicHermiteSpline, (self.x, self.y))

    CubicHermiteSpline.__module__ = "scipy.interpolate._cubic"
    CubicHermiteSpline.__qualname__ = "CubicHermiteSpline"
    sys.modules["scipy.interpolate._cubic"].CubicHermiteSpline = CubicHermiteSpline
    return CubicHermiteSpline


Spline = _install_fake_scipy()


def mkdir(*parts):
    p = os.path.join(OUT, *parts)
    os.makedirs(p, exist_ok=True)
    return p


def dump(obj, path, protocol):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(obj, f, protocol=protocol)


def save_npy(path, arr):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.save(path, arr, allow_pickle=False)


def write_text(path, text):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", newline="") as f:
        f.write(text)


def png(path, w, h, value):
    """A w×h grey PNG (no imaging library needed)."""
    raw = b"".join(b"\x00" + bytes([value]) * w for _ in range(h))
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)) \
        + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


# --- reader interop: the same dict at protocols 2..5 ----------------------------------------
def interop():
    d = {
        "f32": np.arange(6, dtype=np.float32).reshape(2, 3) * np.float32(0.5),
        "f64_fortran": np.asfortranarray(np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])),
        "i64": np.array([-1, 2**40], dtype=np.int64),
        "i32": np.array([[7], [-8]], dtype=np.int32),
        "u8": np.array([0, 255], dtype=np.uint8),
        "bool": np.array([True, False, True]),
        "be_f8": np.array([1.5, -2.25], dtype=">f8"),
        "f16": np.array([1.0, -0.5], dtype=np.float16),
        "scalar_f64": np.float64(2.5),
        "scalar_i64": np.int64(-3),
        "scalar_bool": np.bool_(True),
        "list": [1, 2.5, "x", None, True, b"\x00\xff"],
        "tuple": (1, (2, 3)),
        "nested": {1: "a", "k": {"deep": np.zeros((0, 2), dtype=np.float32)}},
        "set": {3},
        "spline": Spline(np.arange(3.0), np.arange(3.0)),
        "big": 2**70,
    }
    shared = np.ones(2, dtype=np.float32)
    d["shared"] = [shared, shared]
    for proto in (2, 3, 4, 5):
        dump(d, os.path.join(OUT, "pickles", f"numpy_p{proto}.pkl"), proto)


# --- EgoPAT3D-DT ------------------------------------------------------------------------------
C1 = "c1_s10_e54_sx100_sy200_ex300_ey250"


def egopat_traj(n, x0, y0, dx, dy, num_preserve=None):
    t = np.arange(n, dtype=np.float64)
    traj2d = np.stack([x0 + dx * t, y0 + dy * t], axis=1).astype(np.float32)
    traj3d = np.stack([0.01 * t, -0.02 * t, 0.5 + 0.0 * t], axis=1)
    d = {"traj2d": traj2d, "traj3d": traj3d}
    d["num_preserve"] = n if num_preserve is None else num_preserve
    return d


def egopat(root, frame_note):
    tr = os.path.join(root, "trajectory_repair")
    # Train (scene 1, record 1): 45 frames, truncated to 40 by the loader.
    dump(egopat_traj(45, 96.0, 54.0, 9.6, 5.4), os.path.join(tr, "1", "bathroomCabinet_1", C1 + ".pkl"), 4)
    save_npy(os.path.join(root, "odometry", "1", "bathroomCabinet_1", C1 + ".npy"), np.tile(np.eye(4), (45, 1, 1)))
    h = np.tile(np.eye(3), (45, 1, 1))
    h[:, 0, 2] = np.arange(45, dtype=np.float64)  # frame k → first frame: shift x by k pixels
    h[:, 1, 2] = -0.5 * np.arange(45, dtype=np.float64)
    save_npy(os.path.join(root, "motion_feats", f"video_clips_hand__1__bathroomCabinet_1__{C1}.npy"), h)
    # Train, scene 3 record 7: not in train (scenes 3/5/6 train on 1-6) but in val.
    dump(egopat_traj(8, 480.0, 270.0, 0.0, 0.0), os.path.join(tr, "3", "kitchenCounter_7", "c5_s1_e8_sx480_sy270_ex480_ey270.pkl"), 2)
    # Val (scene 1, record 8): 12 stored frames, num_preserve 10.
    dump(egopat_traj(12, 0.0, 540.0, 48.0, -27.0, num_preserve=10),
         os.path.join(tr, "1", "bathroomCabinet_8", "c2_s0_e11_sx0_sy540_ex528_ey243.pkl"), 3)
    # Test seen (scene 5 record 8; scenes 5/6 test on 8-9): 7 frames, with frames and GLIP.
    c4 = "c4_s3_e9_sx960_sy0_ex900_ey30"
    dump(egopat_traj(7, 960.0, 0.0, -10.0, 5.0), os.path.join(tr, "5", "microwave_8", c4 + ".pkl"), 5)
    for i in range(7):
        png(os.path.join(root, "video_clips_hand", "5", "microwave_8", c4, f"{i:05}.png"), 8, 4, 10 * i)
    save_npy(os.path.join(root, "glip_feats", f"video_clips_hand__5__microwave_8__{c4}.npy"),
             np.arange(7 * 2 * 7 * 12, dtype=np.float32).reshape(7, 2, 7, 12))
    # Scene 5 record 10 is not a test record for scene 5.
    dump(egopat_traj(5, 1.0, 1.0, 1.0, 1.0), os.path.join(tr, "5", "microwave_10", "c6_s0_e4_sx1_sy1_ex5_ey5.pkl"), 4)
    # Scene 8 is never used.
    dump(egopat_traj(5, 1.0, 1.0, 1.0, 1.0), os.path.join(tr, "8", "sink_9", "c7_s0_e4_sx1_sy1_ex5_ey5.pkl"), 4)
    # Unseen: scene 14 record 1 is excluded, record 2 included; scene 13 record 3 included.
    dump(egopat_traj(5, 1.0, 1.0, 1.0, 1.0), os.path.join(tr, "14", "table_1", "c8_s0_e4_sx1_sy1_ex5_ey5.pkl"), 4)
    dump(egopat_traj(3, 192.0, 108.0, 96.0, 54.0), os.path.join(tr, "14", "table_2", "c9_s0_e2_sx192_sy108_ex384_ey216.pkl"), 4)
    dump(egopat_traj(6, 480.0, 270.0, 0.0, 27.0), os.path.join(tr, "13", "shelf_3", "c10_s0_e5_sx480_sy270_ex480_ey405.pkl"), 2)
    # The mp4 of clip c1 is referenced, not decoded: an empty file marks its place.
    write_text(os.path.join(root, "video_clips_hand", "1", "bathroomCabinet_1", C1 + ".mp4"), "")
    write_text(os.path.join(root, "README.txt"), frame_note)


# --- H2O-PT -----------------------------------------------------------------------------------
K = {"fx": 636.6593, "fy": 636.2520, "cx": 635.2839, "cy": 366.8740, "width": 1280, "height": 720}


def h2o(root):
    write_text(os.path.join(root, "splits", "train.txt"), "sub2_h2_1\n")
    write_text(os.path.join(root, "splits", "val.txt"), "\n")
    write_text(os.path.join(root, "splits", "test.txt"), "sub1_h1_0\n")

    def seg(start, n, x0, dx, z, pose_shift):
        t = np.arange(n, dtype=np.float64)
        traj = np.stack([x0 + dx * t, 0.05 + 0.0 * t, z + 0.0 * t], axis=1)
        c2w = np.tile(np.eye(4), (n, 1, 1))
        c2w[:, 0, 3] = pose_shift  # camera translated along +x in the world
        return {"traj3d": traj, "cam2world": c2w, "start": start, "end": start + n - 1}

    # left: one 40-frame segment (one padded window); right: an 80-frame segment (windows at 0
    # and 15) and a 70-frame segment (one window); x runs far enough to clip at both borders.
    sample = {
        "left_hand": [seg(0, 40, -0.2, 0.01, 0.5, 0.0)],
        "right_hand": [seg(100, 80, -1.0, 0.025, 0.4, 0.1), seg(200, 70, 0.0, 0.0, 0.5, 0.0)],
        "intrinsics": dict(K),
    }
    dump(sample, os.path.join(root, "traj", "sub1_h1_0.pkl"), 4)
    # Motion features per video: H_t shifts by (t, 2t) so re-anchoring gives (j, 2j).
    m = np.tile(np.eye(3), (270, 1, 1))
    m[:, 0, 2] = np.arange(270.0)
    m[:, 1, 2] = 2.0 * np.arange(270.0)
    save_npy(os.path.join(root, "motion_feats", "video__sub1_h1_0.npy"), m)
    dump({"left_hand": [], "right_hand": [seg(5, 10, 0.0, 0.0, 0.5, 0.0)], "intrinsics": dict(K)},
         os.path.join(root, "traj", "sub2_h2_1.pkl"), 2)


# --- OCT labels (EK100, EK55, EGTEA) ----------------------------------------------------------
def oct_label(frames, right, left, contacts):
    n = len(frames)
    homs = []
    for k in range(n):
        h = np.eye(3)
        h[0, 2] = 2.0 * k
        h[1, 2] = -1.0 * k
        homs.append(h)
    hands = {}
    for side, traj in (("RIGHT", right), ("LEFT", left)):
        if traj is None:
            continue
        traj = np.asarray(traj, dtype=np.float32)
        hands[side] = {
            "traj": traj,
            "fill_indices": list(range(0, n, 2)),
            "fit_curve": [Spline(np.arange(n), traj[:, 0]), Spline(np.arange(n), traj[:, 1])],
            "centers": None,
        }
    return {
        "frame_indices": list(frames),
        "homography": homs,
        "contact": np.array([False] * (n - 1) + [True]),
        "hand_trajs": hands,
        "obj_trajs": {"traj": np.zeros((n, 2), dtype=np.float32), "fill_indices": [0], "centers": None},
        "affordance": {
            "RIGHT": np.array([10, 20, 30, 40]),
            "select_points": np.asarray(contacts, dtype=np.float32).reshape(-1, 2) + 1.0,
            "select_points_homo": np.asarray(contacts, dtype=np.float32).reshape(-1, 2),
            "obj_bbox": np.array([1, 2, 3, 4]),
        },
    }


EK100_TRAIN_HEADER = ("narration_id,participant_id,video_id,narration_timestamp,start_timestamp,stop_timestamp,"
                      "start_frame,stop_frame,narration,verb,verb_class,noun,noun_class,all_nouns,all_noun_classes\n")


def ek100(root):
    ann = os.path.join(root, "common", "epic-kitchens-100-annotations")
    write_text(os.path.join(ann, "EPIC_100_train.csv"), EK100_TRAIN_HEADER
               + "P01_01_0,P01,P01_01,00:00:10.00,00:00:10.02,00:00:12.00,601,720,open tap,open,3,tap,12,\"['tap']\",[12]\n"
               + "P01_01_1,P01,P01_01,00:00:00.20,00:00:00.30,00:00:01.00,30,60,take cup,take,0,cup,7,\"['cup', 'glass']\",\"[7, 9]\"\n"
               + "P01_01_2,P01,P01_01,00:00:20.00,00:00:20.00,00:00:21.00,1200,1260,wash cup,wash,2,cup,7,\"['cup']\",[7]\n")
    write_text(os.path.join(ann, "EPIC_100_validation.csv"), EK100_TRAIN_HEADER
               + "P01_101_0,P01,P01_101,00:00:05.00,00:00:05.00,00:00:06.00,301,330,put plate,put,1,plate,5,\"['plate']\",[5]\n"
               + "P01_101_1,P01,P01_101,00:00:09.00,00:00:09.00,00:00:10.00,451,500,cut onion,cut,7,onion,20,\"['onion']\",[20]\n")
    write_text(os.path.join(ann, "EPIC_100_test_timestamps.csv"),
               "narration_id,participant_id,video_id,start_timestamp,stop_timestamp,start_frame,stop_frame\n"
               "P02_01_0,P02,P02_01,00:00:01.00,00:00:02.00,60,120\n")
    write_text(os.path.join(ann, "EPIC_100_video_info.csv"),
               "video_id,duration,fps,resolution\nP01_01,600.0,59.94,1920x1080\nP01_101,300.0,50.0,1920x1080\n")
    data = os.path.join(root, "data", "ek100")
    write_text(os.path.join(data, "video_info.json"), json.dumps([0, 1, 3]))
    # uid 0 (train): 9-frame window (step 2), right hand only.
    right0 = [[228.0 + 4 * k, 128.0 - 2 * k] for k in range(9)]
    dump(oct_label(range(541, 550), right0, None, [[100.0, 50.0], [110.0, 60.0]]),
         os.path.join(data, "labels", "label_0.pkl"), 4)
    dump(oct_label(range(1, 6), [[1, 1]] * 5, None, [[0, 0]]), os.path.join(data, "labels", "label_1.pkl"), 4)
    # uid 3 (validation row 0): 5-frame window (step 1), both hands; the left leaves the image.
    right3 = [[45.6 * k, 25.6 * k] for k in range(5)]
    left3 = [[400.0 + 20 * k, 200.0] for k in range(5)]
    dump(oct_label([241, 247, 253, 259, 265], right3, left3, [[228.0, 128.0]]),
         os.path.join(data, "labels", "label_3.pkl"), 2)
    # uid 4 (validation row 1) has eval labels only: the affordance ("eval") split.
    dump({4: {"RIGHT": np.array([[0.5, 0.5], [0.55, 0.5], [0.6, 0.5], [0.65, 0.5], [0.7, 0.5]]),
              "norm_contacts": np.array([[0.7, 0.5], [0.72, 0.52], [0.74, 0.54]])}},
         os.path.join(data, "ek100_eval_labels.pkl"), 4)
    # Past hand boxes and Diff-IP2D's homography cache for uid 0 (train), at 59.94 fps.
    fps = 59.94
    t0 = 600 / fps - 1.0
    past = [int(np.floor(max(0.0, t0 - (10 - k) / 4.0) * fps)) + 1 for k in range(1, 11)]
    boxes = {}
    for i, f in enumerate(past[:-1]):
        key = f"P01/rgb_frames/P01_01/frame_{f:010}.jpg"
        boxes[key] = {"HAND_RIGHT_BBOX": [0.1 + 0.02 * i, 0.2, 0.2 + 0.02 * i, 0.4],
                      "HAND_LEFT_BBOX": None if i % 2 else [0.6, 0.6, 0.7, 0.8]}
    write_text(os.path.join(data, "hand_boxes.json"), json.dumps(boxes, indent=1, sort_keys=True))
    cache = np.tile(np.eye(3), (10, 1, 1))
    cache[:, 0, 2] = 4.0 * np.arange(10)  # frame k → first observed: shift x by 4k px
    save_npy(os.path.join(root, "data", "homos_train", "P01", "homo", "P01_01", f"frame_{past[0]:010}.npy"), cache)
    return past


def ek55(root):
    ann = os.path.join(root, "common", "epic-kitchens-55-annotations")
    write_text(os.path.join(ann, "EPIC_train_action_labels.csv"),
               "uid,participant_id,video_id,narration,start_timestamp,stop_timestamp,start_frame,stop_frame,"
               "verb,verb_class,noun,noun_class,all_nouns,all_noun_classes\n"
               "10,P03,P03_02,open door,00:00:05.00,00:00:06.00,301,360,open,3,door,8,\"['door']\",[8]\n"
               "11,P03,P03_02,close door,00:00:08.00,00:00:09.00,481,540,close,4,door,8,\"['door']\",[8]\n"
               "12,P03,P03_02,wash pan,00:00:12.00,00:00:13.00,721,780,wash,2,pan,9,\"['pan']\",[9]\n")
    write_text(os.path.join(ann, "EPIC_video_info.csv"), "video,resolution,duration,fps\nP03_02,1920x1080,100.0,60.0\n")
    rul = os.path.join(root, "common", "rulstm", "RULSTM", "data", "ek55")
    write_text(os.path.join(rul, "training.csv"), "10,P03_02,301,360,3,8,100\n12,P03_02,721,780,2,9,55\n")
    write_text(os.path.join(rul, "validation.csv"), "11,P03_02,481,540,4,8,101\n")
    data = os.path.join(root, "data", "ek55")
    write_text(os.path.join(data, "video_info.json"), json.dumps([10, 11]))
    dump(oct_label([241, 247, 253, 259, 265], [[228.0, 128.0]] * 5, [[114.0, 64.0 + 32 * k] for k in range(5)], [[0.0, 0.0]]),
         os.path.join(data, "labels", "label_10.pkl"), 3)
    dump(oct_label([361, 367, 373, 379, 385], None, None, []), os.path.join(data, "labels", "label_11.pkl"), 4)
    dump({12: {"LEFT": np.array([[0.1, 0.9]] * 5), "norm_contacts": np.array([[0.2, 0.8]])}},
         os.path.join(data, "ek55_eval_labels.pkl"), 2)


def egtea(root):
    write_text(os.path.join(root, "egtea.csv"), "uid,video_id,start_frame,verb_class\n0,OP01-R01-PastaSalad,145,6\n")
    dump({0: {"RIGHT": np.array([[0.25, 0.75]] * 5), "LEFT": np.array([[1.2, 0.5]] * 5),
              "norm_contacts": np.array([[0.3, 0.7], [0.31, 0.71]])},
          5: {"RIGHT": np.array([[0.5, 0.5]] * 5), "norm_contacts": np.array([[0.5, 0.5]])}},
         os.path.join(root, "data", "egtea", "egtea_eval_labels.pkl"), 4)


def synth(root):
    tr = os.path.join(root, "trajectory_repair")
    dump(egopat_traj(10, 32.0, 18.0, 16.0, 9.0), os.path.join(tr, "1", "room_1", "c0.pkl"), 4)
    dump(egopat_traj(5, 160.0, 90.0, 0.0, 0.0), os.path.join(tr, "13", "room_1", "c1.pkl"), 4)
    manifest = {"frame_size": [320, 180], "fps": 30.0, "clips": [
        {"id": "1/room_1/c0", "split": "train", "hand": "right", "verb": "reach",
         "affordance": [[0.5, 0.25], [0.55, 0.3]], "n_frames": 10, "extra_ground_truth": [1, 2]},
        {"id": "13/room_1/c1", "split": "test_unseen", "hand": "left", "verb": "cut",
         "affordance": [], "n_frames": 5},
    ]}
    write_text(os.path.join(root, "synth_manifest.json"), json.dumps(manifest, indent=1))


def user(root):
    a = os.path.join(root, "with_frames")
    for i in range(4):
        png(os.path.join(a, "frames", f"img_{i:03}.png"), 16, 8, 40 * i)
    write_text(os.path.join(a, "waypoints.csv"), "frame,x,y\n0,4,2\n2,8,4\n3,12,6\n")
    b = os.path.join(root, "json_only")
    write_text(os.path.join(b, "waypoints.json"), json.dumps(
        {"frame_size": [640, 480], "hand": "left", "waypoints": [{"frame": 5, "x": 320, "y": 240}, {"frame": 6, "x": 64, "y": 48}]}))


def main():
    if os.path.isdir(OUT):
        shutil.rmtree(OUT)
    os.makedirs(OUT)
    interop()
    egopat(os.path.join(OUT, "egopat3d"), "EgoPAT3D-DT fixture (USST layout)\n")
    h2o(os.path.join(OUT, "h2o"))
    ek100(os.path.join(OUT, "ek100"))
    ek55(os.path.join(OUT, "ek55"))
    egtea(os.path.join(OUT, "egtea"))
    synth(os.path.join(OUT, "synth"))
    user(os.path.join(OUT, "user"))
    # Self-check: every pickle loads back in Python (numpy arrays, not lists).
    for dirpath, _, files in os.walk(OUT):
        for f in files:
            if f.endswith(".pkl"):
                with open(os.path.join(dirpath, f), "rb") as fh:
                    pickle.load(fh)
    total = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(OUT) for f in fs)
    print(f"wrote {OUT} ({total} bytes)")


if __name__ == "__main__":
    main()
