//! Metric tables as markdown.

use madiff_eval::MetricSet;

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
