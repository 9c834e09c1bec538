//! EgoPAT3D-DT naming: splits by scene and record number, record folder names, clip names and
//! the paths of every file a clip writes, as the USST and MADiff EgoPAT3D-DT loaders expect them.

use madiff_data::adapters::{egopat_split_records, EGOPAT_SEEN_SCENES, EGOPAT_UNSEEN_SCENES};
use rand::seq::SliceRandom;
use rand::Rng;
use std::path::{Path, PathBuf};

/// A dataset split: madiff-data's, whose EgoPAT3D-DT record rules the synthetic world follows.
pub use madiff_data::Split;

/// The split a `(scene, record)` pair belongs to, or `None` when the loaders use it nowhere.
/// The rules are [`egopat_split_records`], the ones the EgoPAT3D-DT adapter loads by.
pub fn split_of(scene: u32, record: u32) -> Option<Split> {
    Split::ALL.into_iter().find(|&s| egopat_split_records(s, scene).contains(&record))
}

/// Scene folder stems (record folders are `<stem>_<record>`), one per scene id 1–15.
const SCENE_STEMS: [&str; 15] = [
    "bathroomCabinet",
    "bathroomCounter",
    "bin",
    "desk",
    "drawer",
    "kitchenCounter",
    "kitchenCupboard",
    "kitchenSink",
    "microwave",
    "nightstand",
    "pantryShelf",
    "smallBins",
    "stoveTop",
    "windowsillAC",
    "woodenTable",
];

/// The record folder name, e.g. `kitchenCounter_3`.
pub fn record_dir(scene: u32, record: u32) -> String {
    let stem = SCENE_STEMS.get((scene as usize).wrapping_sub(1)).copied().unwrap_or("scene");
    format!("{stem}_{record}")
}

/// Clip name `c<id>_s<start>_e<end>_sx<x>_sy<y>_ex<x>_ey<y>` (frames in the virtual recording;
/// hand centre in pixels at the first and last frame, rounded and clamped into the image).
pub fn clip_name(
    id: usize,
    start: usize,
    end: usize,
    first: [f64; 2],
    last: [f64; 2],
    size: (u32, u32),
) -> String {
    let px = |v: f64, n: u32| v.round().clamp(0.0, (n.max(1) - 1) as f64) as i64;
    format!(
        "c{id}_s{start}_e{end}_sx{}_sy{}_ex{}_ey{}",
        px(first[0], size.0),
        px(first[1], size.1),
        px(last[0], size.0),
        px(last[1], size.1)
    )
}

/// Assign `n` clips to splits in proportion to `weights` (largest remainder; in the order of
/// [`Split::ALL`], as [`crate::SplitMix::weights`] gives them), in a shuffled order drawn from
/// `rng`.
pub fn assign_splits(n: usize, weights: [f64; 4], rng: &mut impl Rng) -> Vec<Split> {
    let total: f64 = weights.iter().sum();
    let exact: Vec<f64> = weights.iter().map(|w| w / total * n as f64).collect();
    let mut counts: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut order: Vec<usize> = (0..4).collect();
    order.sort_by(|&a, &b| {
        (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())).then(a.cmp(&b))
    });
    let mut left = n - counts.iter().sum::<usize>();
    for &i in order.iter().cycle() {
        if left == 0 {
            break;
        }
        if weights[i] > 0.0 {
            counts[i] += 1;
            left -= 1;
        }
    }
    let mut out: Vec<Split> =
        Split::ALL.iter().zip(&counts).flat_map(|(&s, &c)| std::iter::repeat_n(s, c)).collect();
    out.shuffle(rng);
    out
}

/// Draw a `(scene, record)` pair of `split`.
pub fn draw_scene_record(split: Split, rng: &mut impl Rng) -> (u32, u32) {
    let scenes: &[u32] = if split == Split::TestUnseen { &EGOPAT_UNSEEN_SCENES } else { &EGOPAT_SEEN_SCENES };
    let scene = scenes[rng.random_range(0..scenes.len())];
    let recs = egopat_split_records(split, scene);
    (scene, recs[rng.random_range(0..recs.len())])
}

/// Where one clip's files go under the dataset root.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClipPaths {
    /// `trajectory_repair/<scene>/<record>/<clip>.pkl`.
    pub trajectory: PathBuf,
    /// `odometry/<scene>/<record>/<clip>.npy`.
    pub odometry: PathBuf,
    /// `motion_feats/video_clips_hand__<scene>__<record>__<clip>.npy`.
    pub motion: PathBuf,
    /// `video_clips_hand/<scene>/<record>/<clip>/` (frames `00000.jpg`, …).
    pub frames_dir: PathBuf,
}

impl ClipPaths {
    /// The paths of clip `<scene>/<record>/<clip>` under `root`.
    pub fn new(root: &Path, scene: u32, record: &str, clip: &str) -> Self {
        let rel = PathBuf::from(scene.to_string()).join(record);
        Self {
            trajectory: root.join("trajectory_repair").join(&rel).join(format!("{clip}.pkl")),
            odometry: root.join("odometry").join(&rel).join(format!("{clip}.npy")),
            motion: root
                .join("motion_feats")
                .join(format!("video_clips_hand__{scene}__{record}__{clip}.npy")),
            frames_dir: root.join("video_clips_hand").join(&rel).join(clip),
        }
    }

    /// The JPEG of frame `i` (0-based, five digits).
    pub fn frame(&self, i: usize) -> PathBuf {
        self.frames_dir.join(format!("{i:05}.jpg"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn split_of_inverts_the_loader_rules() {
        assert_eq!(split_of(1, 7), Some(Split::Train));
        assert_eq!(split_of(6, 7), Some(Split::Val));
        assert_eq!(split_of(6, 8), Some(Split::Test));
        assert_eq!(split_of(2, 8), Some(Split::Val));
        assert_eq!(split_of(15, 1), Some(Split::TestUnseen));
        assert_eq!(split_of(3, 8), None);
        assert_eq!(split_of(8, 1), None);
        assert_eq!(split_of(14, 1), None);
    }

    #[test]
    fn drawn_pairs_belong_to_their_split() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for split in Split::ALL {
            for _ in 0..200 {
                let (s, r) = draw_scene_record(split, &mut rng);
                assert_eq!(split_of(s, r), Some(split), "scene {s} record {r}");
            }
        }
    }

    #[test]
    fn split_counts_follow_the_weights() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let s = assign_splits(100, [0.7, 0.1, 0.1, 0.1], &mut rng);
        let count = |x: Split| s.iter().filter(|&&v| v == x).count();
        assert_eq!(
            (count(Split::Train), count(Split::Val), count(Split::Test), count(Split::TestUnseen)),
            (70, 10, 10, 10)
        );
        let s = assign_splits(7, [1.0, 0.0, 1.0, 0.0], &mut rng);
        assert_eq!(s.len(), 7);
        assert!(!s.contains(&Split::Val) && !s.contains(&Split::TestUnseen));
    }

    #[test]
    fn names_and_paths() {
        assert_eq!(record_dir(6, 3), "kitchenCounter_3");
        let n = clip_name(12, 600, 639, [100.4, 170.6], [-3.0, 400.0], (320, 180));
        assert_eq!(n, "c12_s600_e639_sx100_sy171_ex0_ey179");
        let p = ClipPaths::new(Path::new("/d"), 6, "kitchenCounter_3", &n);
        assert_eq!(
            p.trajectory,
            Path::new("/d/trajectory_repair/6/kitchenCounter_3").join(format!("{n}.pkl"))
        );
        assert_eq!(
            p.motion,
            Path::new("/d/motion_feats").join(format!("video_clips_hand__6__kitchenCounter_3__{n}.npy"))
        );
        assert_eq!(
            p.frame(7),
            Path::new("/d/video_clips_hand/6/kitchenCounter_3").join(&n).join("00007.jpg")
        );
    }
}
