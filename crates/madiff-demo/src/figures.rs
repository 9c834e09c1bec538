//! The demo's figure of scores over seeds: every method's mean ± std, as error bars.

use crate::report::MethodSpread;
use madiff_eval::{MetricSpread, Spread};
use madiff_experiment::{Result, TrainError};
use madiff_viz::{ErrorBar, ErrorPanel};
use std::collections::BTreeMap;
use std::path::Path;

/// Writes `error_bars.png`: seen ADE, seen FDE and unseen ADE, mean ± std over `seeds` seeds,
/// methods ordered by their mean seen ADE (best at the top).
pub fn error_bars(path: &Path, spread: &BTreeMap<String, MethodSpread>, seeds: usize) -> Result<()> {
    let mut order: Vec<(&String, &MethodSpread)> =
        spread.iter().filter(|(_, m)| m.seen.ade.is_some()).collect();
    order.sort_by(|a, b| mean(a.1.seen.ade).total_cmp(&mean(b.1.seen.ade)));
    let panel = |title: &str,
                 pick: fn(&MethodSpread) -> &MetricSpread,
                 metric: fn(&MetricSpread) -> Option<Spread>| {
        ErrorPanel {
            title: title.to_string(),
            bars: order
                .iter()
                .filter_map(|(name, m)| {
                    metric(pick(m)).map(|s| ErrorBar { name: name.to_string(), mean: s.mean, std: s.std })
                })
                .collect(),
        }
    };
    let panels = [
        panel("seen ADE (lower is better)", |m| &m.seen, |s| s.ade),
        panel("seen FDE", |m| &m.seen, |s| s.fde),
        panel("unseen ADE", |m| &m.unseen, |s| s.ade),
    ];
    let panels: Vec<ErrorPanel> = panels.into_iter().filter(|p| !p.bars.is_empty()).collect();
    let title = format!("mean ± std over {seeds} training seed{}", if seeds == 1 { "" } else { "s" });
    madiff_viz::error_bars(path, &title, &panels).map_err(|e| TrainError::input(path, "png", e.to_string()))
}

fn mean(s: Option<Spread>) -> f64 {
    s.map_or(f64::INFINITY, |s| s.mean)
}
