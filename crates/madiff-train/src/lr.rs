//! Learning-rate schedules: linear warm-up, then constant or cosine decay.

use madiff_experiment::config::{LrSchedule, OptimConfig};

/// The learning rate at 0-based `step` of a run of `total` steps.
pub fn learning_rate(o: &OptimConfig, step: usize, total: usize) -> f64 {
    if step < o.warmup_steps {
        return o.lr * (step + 1) as f64 / o.warmup_steps as f64;
    }
    match o.schedule {
        LrSchedule::Constant => o.lr,
        LrSchedule::Cosine => {
            let span = total.saturating_sub(o.warmup_steps).max(1) as f64;
            let p = ((step - o.warmup_steps) as f64 / span).min(1.0);
            o.lr * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_then_cosine_to_zero() {
        let o = OptimConfig { lr: 1.0, warmup_steps: 10, schedule: LrSchedule::Cosine, ..Default::default() };
        assert!((learning_rate(&o, 0, 110) - 0.1).abs() < 1e-12);
        assert!((learning_rate(&o, 9, 110) - 1.0).abs() < 1e-12);
        assert!((learning_rate(&o, 10, 110) - 1.0).abs() < 1e-12);
        assert!((learning_rate(&o, 60, 110) - 0.5).abs() < 1e-12);
        assert!(learning_rate(&o, 109, 110) < 1e-3);
        let c = OptimConfig { schedule: LrSchedule::Constant, ..o };
        assert_eq!(learning_rate(&c, 100, 110), 1.0);
    }
}
