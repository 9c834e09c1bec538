//! Metric tables as markdown.

use madiff_eval::{rank_with_ties, MetricSet, MetricSpread, Spread};

fn cell(v: Option<f64>) -> String {
    v.map_or("–".to_string(), |x| format!("{x:.4}"))
}

/// A markdown table with one row per named metric set.
pub fn markdown_table(rows: &[(String, MetricSet)]) -> String {
    let mut s =
        String::from("| method | ADE | FDE | WDE | SIM | AUC-J | NSS |\n|---|---|---|---|---|---|---|\n");
    for (name, m) in rows {
        s.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            cell(m.ade),
            cell(m.fde),
            cell(m.wde),
            cell(m.sim),
            cell(m.auc_j),
            cell(m.nss)
        ));
    }
    s
}

fn spread_cell(v: Option<Spread>) -> String {
    v.map_or("–".to_string(), |s| s.display(4))
}

/// A markdown table of mean ± std per group of runs (`name`, its runs' metric sets), ranked by
/// mean ADE: a group whose mean differs from the one ranked above it by less than the larger
/// std shares its rank.
pub fn spread_table(groups: &[(String, Vec<MetricSet>)]) -> String {
    let spreads: Vec<MetricSpread> = groups.iter().map(|(_, runs)| MetricSpread::of(runs)).collect();
    let ranks = rank_with_ties(&spreads.iter().map(|s| s.ade).collect::<Vec<_>>(), true);
    let mut s = String::from(
        "| rank | method | runs | ADE | FDE | WDE | SIM | AUC-J | NSS |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (i, rank) in ranks {
        let (m, (name, runs)) = (&spreads[i], &groups[i]);
        s.push_str(&format!(
            "| {} | {name} | {} | {} | {} | {} | {} | {} | {} |\n",
            rank.map_or("–".into(), |r| r.to_string()),
            runs.len(),
            spread_cell(m.ade),
            spread_cell(m.fde),
            spread_cell(m.wde),
            spread_cell(m.sim),
            spread_cell(m.auc_j),
            spread_cell(m.nss)
        ));
    }
    s
}
