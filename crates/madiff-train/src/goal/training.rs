//! Fitting the goal detector on the training clips: seeded epochs (each clip once as it is and
//! once mirrored), cosine-decayed AdamW, and the choice between candidate initialisations.

use candle_core::{DType, Tensor};
use madiff_experiment::error::{Result, TrainError};
use madiff_experiment::goal::GoalDetector;
use madiff_experiment::prepare::Prepared;
use madiff_experiment::seeds::Seeds;
use madiff_model::optim::{AdamW, AdamWConfig};
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use std::collections::HashMap;

/// Trains `det` on the clips that carry a goal for its configured epochs; every epoch sees each
/// clip once as it is and once mirrored, in an order from the `goal.shuffle` stream of
/// `seeds`. Returns each epoch's mean loss.
pub fn train_detector(
    det: &GoalDetector,
    items: &[&Prepared],
    seeds: Seeds,
    on_epoch: impl FnMut(usize, f64),
) -> Result<Vec<f64>> {
    DetectorRun::new(det).train(det, items, seeds, det.config().epochs, on_epoch)
}

/// A detector's optimiser part-way through its schedule: [`DetectorRun::train`] continues it.
pub struct DetectorRun {
    opt: AdamW,
    epoch: usize,
}

impl DetectorRun {
    /// AdamW over the parameters of `det`, at epoch 0.
    pub fn new(det: &GoalDetector) -> Self {
        let opt = AdamW::new(
            det.store().vars().into_iter().map(|(n, v)| (n, v, 0.01)).collect(),
            AdamWConfig { lr: det.config().lr, ..AdamWConfig::default() },
        );
        Self { opt, epoch: 0 }
    }

    /// Trains `det` (the detector this run was made for) up to epoch `until` of its schedule;
    /// returns those epochs' mean losses. Training in pieces gives the same weights as training
    /// at once.
    pub fn train(
        &mut self,
        det: &GoalDetector,
        items: &[&Prepared],
        seeds: Seeds,
        until: usize,
        mut on_epoch: impl FnMut(usize, f64),
    ) -> Result<Vec<f64>> {
        let cfg = det.config();
        let labelled: Vec<&Prepared> = items.iter().copied().filter(|p| p.goal.is_some()).collect();
        if labelled.is_empty() {
            return Err(TrainError::input(
                "<training clips>",
                "goal",
                "no training clip has an annotated last point to train the goal detector on",
            ));
        }
        let examples: Vec<(usize, bool)> =
            (0..labelled.len()).flat_map(|i| [(i, false), (i, true)]).collect();
        let steps_per_epoch = examples.len().div_ceil(cfg.batch_size);
        let total = (steps_per_epoch * cfg.epochs).max(1);
        let until = until.min(cfg.epochs);
        let mut losses = Vec::with_capacity(until.saturating_sub(self.epoch));
        let mut step = self.epoch * steps_per_epoch;
        for epoch in self.epoch..until {
            let mut order = examples.clone();
            order.shuffle(&mut StdRng::seed_from_u64(seeds.indexed("goal.shuffle", epoch as u64)));
            let (mut sum, mut n) = (0.0, 0usize);
            for chunk in order.chunks(cfg.batch_size) {
                let lr = cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * step as f64 / total as f64).cos());
                self.opt.set_lr(lr);
                step += 1;
                let batch: Vec<&Prepared> = chunk.iter().map(|&(i, _)| labelled[i]).collect();
                let mirror: Vec<bool> = chunk.iter().map(|&(_, m)| m).collect();
                let goals: Vec<Option<[f32; 2]>> = chunk
                    .iter()
                    .map(|&(i, m)| labelled[i].goal.map(|g| if m { [-g[0], g[1]] } else { g }))
                    .collect();
                let x = det.stack(&batch, &mirror)?;
                let Some(loss) = det.loss(&det.logits(&x)?, &goals, cfg.sigma)? else { continue };
                let value = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
                if !value.is_finite() {
                    return Err(TrainError::Diverged {
                        epoch: epoch + 1,
                        step,
                        msg: format!("goal detector loss {value}"),
                        last_good: "none written yet (the detector trains before the model)".into(),
                    });
                }
                let grads = loss.backward()?;
                self.opt.step(&grads)?;
                sum += value;
                n += 1;
            }
            let mean = sum / n.max(1) as f64;
            on_epoch(epoch + 1, mean);
            losses.push(mean);
            self.epoch = epoch + 1;
        }
        Ok(losses)
    }
}

/// Trains `det`. With several candidates, every candidate initialisation (candidate 0 is `det`'s
/// own, candidate k > 0 is drawn from the `goal.candidate` stream) trains for the probe epochs;
/// the one nearest the validation clips' goals (the training clips' without validation goals)
/// trains on, and its weights end in `det`. Returns its losses, each candidate's probe error
/// and the chosen candidate.
pub fn train_chosen(
    det: &GoalDetector,
    train: &[&Prepared],
    val: &[&Prepared],
    seeds: Seeds,
    mut on_epoch: impl FnMut(usize, f64),
) -> Result<(Vec<f64>, Vec<f64>, usize)> {
    let cfg = det.config();
    if cfg.candidates <= 1 {
        return Ok((train_detector(det, train, seeds, on_epoch)?, Vec::new(), 0));
    }
    let judge = if val.iter().any(|p| goal_in_frame(p)) { val } else { train };
    let device = det.store().device();
    let mut probes = Vec::with_capacity(cfg.candidates);
    let mut best: Option<(f64, usize, GoalDetector, DetectorRun, Vec<f64>)> = None;
    for k in 0..cfg.candidates {
        let cand =
            GoalDetector::new(device, seeds.indexed("goal.candidate", k as u64), det.input_size(), cfg)?;
        if k == 0 {
            // Candidate 0 starts where the run's own detector does.
            let own: HashMap<String, Tensor> = det.store().tensors().into_iter().collect();
            cand.load(&own, std::path::Path::new("<goal detector>"))?;
        }
        let mut run = DetectorRun::new(&cand);
        let losses = run.train(&cand, train, seeds, cfg.probe_epochs, &mut on_epoch)?;
        let (err, _) = goal_error(&cand, judge)?;
        tracing::info!(candidate = k, error = err, "goal detector candidate probed");
        probes.push(err);
        if best.as_ref().is_none_or(|b| err < b.0) {
            best = Some((err, k, cand, run, losses));
        }
    }
    let Some((_, chosen, cand, mut run, mut losses)) = best else {
        return Err(TrainError::config("<goal detector>", "features.goal.candidates", "no candidate"));
    };
    losses.extend(run.train(&cand, train, seeds, cfg.epochs, &mut on_epoch)?);
    let trained: HashMap<String, Tensor> = cand.store().tensors().into_iter().collect();
    det.load(&trained, std::path::Path::new("<goal detector>"))?;
    Ok((losses, probes, chosen))
}

/// True when the clip's goal lies inside its last observed frame (centred coordinates).
fn goal_in_frame(p: &Prepared) -> bool {
    p.goal.is_some_and(|g| g[0].abs() < 0.5 && g[1].abs() < 0.5)
}

/// Mean distance (centred frame units) between located and true goals of the clips that have
/// one inside the frame, and the same for always answering the mean true goal.
pub fn goal_error(det: &GoalDetector, items: &[&Prepared]) -> Result<(f64, f64)> {
    let labelled: Vec<&Prepared> = items.iter().copied().filter(|p| goal_in_frame(p)).collect();
    if labelled.is_empty() {
        return Ok((f64::NAN, f64::NAN));
    }
    let mut found = Vec::with_capacity(labelled.len());
    for chunk in labelled.chunks(32) {
        found.extend(det.locate_items(chunk)?.to_vec2::<f32>()?);
    }
    let goals: Vec<[f32; 2]> = labelled.iter().filter_map(|p| p.goal).collect();
    let n = goals.len() as f64;
    let mean = goals.iter().fold([0.0f64; 2], |a, g| [a[0] + g[0] as f64 / n, a[1] + g[1] as f64 / n]);
    let dist =
        |a: [f64; 2], b: [f32; 2]| ((a[0] - b[0] as f64).powi(2) + (a[1] - b[1] as f64).powi(2)).sqrt();
    let err = found.iter().zip(&goals).map(|(f, g)| dist([f[0] as f64, f[1] as f64], *g)).sum::<f64>() / n;
    let base = goals.iter().map(|g| dist(mean, *g)).sum::<f64>() / n;
    Ok((err, base))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use madiff_experiment::config::GoalConfig;
    use rand::Rng;

    const SIZE: [usize; 2] = [24, 14];

    /// A grey (3, 14, 24) frame with a white 2×2 square at pixel (x, y), its goal label there.
    fn item(index: usize, x: usize, y: usize) -> Prepared {
        let [w, h] = SIZE;
        let mut img = vec![-0.2f32; 3 * w * h];
        for c in 0..3 {
            for dy in 0..2 {
                for dx in 0..2 {
                    img[(c * h + y + dy) * w + x + dx] = 0.5;
                }
            }
        }
        let goal = [(x as f32 + 1.0) / w as f32 - 0.5, (y as f32 + 1.0) / h as f32 - 0.5];
        Prepared {
            index,
            n_valid: 2,
            n_obs: 1,
            traj: vec![0.0; 4],
            motion: vec![0.0; 18],
            image: Some(img),
            visual: None,
            frame_size: (240, 140),
            origin: [0.5, 0.5],
            goal: Some(goal),
            located_goal: None,
            canvas: madiff_data::Canvas::Local,
        }
    }

    fn items(n: usize, seed: u64) -> Vec<Prepared> {
        let mut rng = StdRng::seed_from_u64(seed);
        (0..n).map(|i| item(i, rng.random_range(1..21), rng.random_range(1..11))).collect()
    }

    fn detector(cfg: &GoalConfig) -> GoalDetector {
        GoalDetector::new(&Device::Cpu, 5, SIZE, cfg).unwrap()
    }

    fn values(det: &GoalDetector) -> Vec<(String, Vec<f32>)> {
        det.store()
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
            .collect()
    }

    #[test]
    fn locate_answers_the_peak_cell_and_its_share() {
        let det = detector(&GoalConfig::default());
        let (gh, gw) = det.grid();
        assert_eq!((gh, gw), (7, 12));
        let mut v = vec![0f32; gh * gw];
        v[3 * gw + 9] = 20.0;
        let found = det.locate(&Tensor::from_vec(v, (1, gh * gw), &Device::Cpu).unwrap()).unwrap();
        let f = found.to_vec2::<f32>().unwrap()[0].clone();
        assert!((f[0] - (9.5 / 12.0 - 0.5)).abs() < 1e-4 && (f[1] - (3.5 / 7.0 - 0.5)).abs() < 1e-4, "{f:?}");
        assert!(f[2] > 0.999, "confidence {}", f[2]);
    }

    #[test]
    fn the_loss_reaches_every_parameter_and_prefers_scores_at_the_goal() {
        let det = detector(&GoalConfig { depth: 2, ..GoalConfig::default() });
        let train = items(4, 1);
        let refs: Vec<&Prepared> = train.iter().collect();
        let x = det.stack(&refs, &[]).unwrap();
        let goals: Vec<_> = refs.iter().map(|p| p.goal).collect();
        let loss = det.loss(&det.logits(&x).unwrap(), &goals, 1.0).unwrap().unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in det.store().vars() {
            let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} has no gradient"));
            assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
        // Scores that are the target's own log-density cost less than flat ones.
        let (gh, gw) = det.grid();
        let g = goals[0].unwrap();
        let (gx, gy) = ((g[0] + 0.5) * gw as f32, (g[1] + 0.5) * gh as f32);
        let peaked: Vec<f32> = (0..gh * gw)
            .map(|i| {
                let (dx, dy) = ((i % gw) as f32 + 0.5 - gx, (i / gw) as f32 + 0.5 - gy);
                -(dx * dx + dy * dy) / 2.0
            })
            .collect();
        let ce = |v: Vec<f32>| {
            let t = Tensor::from_vec(v, (1, gh * gw), &Device::Cpu).unwrap();
            det.loss(&t, &goals[..1], 1.0).unwrap().unwrap().to_scalar::<f32>().unwrap()
        };
        assert!(ce(peaked) < ce(vec![0.0; gh * gw]) - 1.0);
        // No goal inside the frame: no loss.
        let flat = Tensor::zeros((1, gh * gw), DType::F32, &Device::Cpu).unwrap();
        assert!(det.loss(&flat, &[Some([0.7, 0.0])], 1.0).unwrap().is_none());
    }

    #[test]
    fn it_learns_to_find_a_pattern_at_places_it_never_saw() {
        let cfg =
            GoalConfig { width: 8, depth: 2, epochs: 25, lr: 1e-2, batch_size: 8, ..GoalConfig::default() };
        let det = detector(&cfg);
        let (train, test) = (items(48, 1), items(24, 2));
        let tr: Vec<&Prepared> = train.iter().collect();
        let te: Vec<&Prepared> = test.iter().collect();
        let (before, _) = goal_error(&det, &te).unwrap();
        let losses = train_detector(&det, &tr, Seeds::new(7), |_, _| {}).unwrap();
        assert_eq!(losses.len(), cfg.epochs);
        assert!(losses[cfg.epochs - 1] < losses[0], "{losses:?}");
        let (after, mean_goal) = goal_error(&det, &te).unwrap();
        assert!(
            after < 0.25 * mean_goal && after < before,
            "error {after} (before {before}, mean goal {mean_goal})"
        );
    }

    #[test]
    fn training_is_seeded() {
        let cfg = GoalConfig { width: 4, depth: 1, epochs: 2, ..GoalConfig::default() };
        let run = || {
            let det = detector(&cfg);
            let train = items(12, 3);
            train_detector(&det, &train.iter().collect::<Vec<_>>(), Seeds::new(9), |_, _| {}).unwrap();
            values(&det)
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn training_in_pieces_equals_training_at_once() {
        let cfg = GoalConfig { width: 4, depth: 1, epochs: 4, ..GoalConfig::default() };
        let train = items(12, 3);
        let tr: Vec<&Prepared> = train.iter().collect();
        let a = detector(&cfg);
        let whole = train_detector(&a, &tr, Seeds::new(9), |_, _| {}).unwrap();
        let b = detector(&cfg);
        let mut run = DetectorRun::new(&b);
        let mut pieces = run.train(&b, &tr, Seeds::new(9), 1, |_, _| {}).unwrap();
        pieces.extend(run.train(&b, &tr, Seeds::new(9), 4, |_, _| {}).unwrap());
        assert_eq!(whole, pieces);
        assert_eq!(values(&a), values(&b));
    }

    #[test]
    fn the_best_probed_candidate_trains_on_and_ends_in_the_detector() {
        let cfg = GoalConfig {
            width: 4,
            depth: 1,
            epochs: 3,
            lr: 1e-2,
            batch_size: 8,
            candidates: 3,
            probe_epochs: 1,
            ..GoalConfig::default()
        };
        let (train, val) = (items(24, 1), items(12, 2));
        let (tr, va): (Vec<&Prepared>, Vec<&Prepared>) = (train.iter().collect(), val.iter().collect());
        let seeds = Seeds::new(4);
        let det = detector(&cfg);
        let mut epochs = 0;
        let (losses, probes, chosen) = train_chosen(&det, &tr, &va, seeds, |_, _| epochs += 1).unwrap();
        assert_eq!((losses.len(), probes.len(), epochs), (3, 3, 5));
        assert!(probes.iter().all(|&p| probes[chosen] <= p), "{probes:?} chose {chosen}");
        // The detector ends as the chosen candidate trained for the whole schedule.
        let again = if chosen == 0 {
            detector(&cfg)
        } else {
            GoalDetector::new(&Device::Cpu, seeds.indexed("goal.candidate", chosen as u64), SIZE, &cfg)
                .unwrap()
        };
        train_detector(&again, &tr, seeds, |_, _| {}).unwrap();
        assert_eq!(values(&det), values(&again));
        // One candidate: the run's own initialisation, no probes.
        let one = GoalConfig { candidates: 1, ..cfg };
        let det = detector(&one);
        let (_, probes, chosen) = train_chosen(&det, &tr, &va, seeds, |_, _| {}).unwrap();
        assert!(probes.is_empty() && chosen == 0);
    }

    #[test]
    fn an_odd_frame_size_is_refused() {
        assert!(GoalDetector::new(&Device::Cpu, 1, [25, 14], &GoalConfig::default()).is_err());
    }

    #[test]
    fn a_larger_frame_is_seen_at_the_detectors_own_size() {
        let [w, h] = SIZE;
        let small = item(0, 6, 4);
        // The same frame at twice the size, each pixel a 2×2 block.
        let img = small.image.as_ref().unwrap();
        let big_img: Vec<f32> = (0..3 * 4 * w * h)
            .map(|i| (i / (2 * w), i % (2 * w)))
            .map(|(r, x)| img[(r / 2) * w + x / 2])
            .collect();
        let big = Prepared { image: Some(big_img), ..small.clone() };
        let cfg = GoalConfig { input_size: Some(SIZE), ..GoalConfig::default() };
        let det_big = GoalDetector::new(&Device::Cpu, 5, [2 * w, 2 * h], &cfg).unwrap();
        let det_small = GoalDetector::new(&Device::Cpu, 5, SIZE, &GoalConfig::default()).unwrap();
        assert_eq!(det_big.detector_size(), SIZE);
        assert_eq!(det_big.grid(), det_small.grid());
        let a = det_big.stack(&[&big], &[true]).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = det_small.stack(&[&small], &[true]).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6));
        assert_eq!(det_big.locate_one(&big).unwrap(), det_small.locate_one(&small).unwrap());
        // A frame of the detector's own size is not what this one reads; a factor must be whole.
        let e = det_big.stack(&[&small], &[]).unwrap_err().to_string();
        assert!(e.contains("48×28"), "{e}");
        assert!(GoalDetector::new(&Device::Cpu, 5, [2 * w + 2, 2 * h], &cfg).is_err());
    }

    #[test]
    fn annotations_are_the_answer_for_each_clip_alone_and_weights_round_trip() {
        let cfg = GoalConfig { width: 4, depth: 1, epochs: 1, ..GoalConfig::default() };
        let det = detector(&cfg);
        let mut clips = items(5, 6);
        madiff_experiment::goal::annotate(&det, &mut clips).unwrap();
        let refs: Vec<&Prepared> = clips.iter().collect();
        let batch = det.locate_items(&refs).unwrap().to_vec2::<f32>().unwrap();
        for (p, row) in clips.iter().zip(&batch) {
            let f = p.located_goal.unwrap();
            for k in 0..3 {
                assert!((f[k] - row[k]).abs() < 1e-5, "{f:?} vs {row:?}");
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("goal.safetensors");
        super::super::stage::save_weights(&det, &path).unwrap();
        let other = GoalDetector::new(&Device::Cpu, 99, SIZE, &cfg).unwrap();
        assert_ne!(values(&other), values(&det));
        super::super::stage::load_weights(&other, &path).unwrap();
        assert_eq!(values(&other), values(&det));
    }
}
