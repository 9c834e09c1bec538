//! Which clips a process prepares: `--shard I/N` (0-based `I`), or the index and count that a
//! batch scheduler hands its array tasks. Clip `k` of the split's sorted job list belongs to
//! shard `k mod N`, so every clip is in exactly one shard and shards need no coordination.

use std::fmt;

/// One of `count` disjoint parts of a job list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based index of this part.
    pub index: usize,
    /// Number of parts (at least 1).
    pub count: usize,
}

/// Environment variable a Kubernetes Indexed Job sets to the pod's 0-based index.
pub const K8S_INDEX_VAR: &str = "JOB_COMPLETION_INDEX";
/// Environment variable giving the number of shards next to [`K8S_INDEX_VAR`] (Kubernetes does not
/// expose `spec.completions` to the pod; the manifest sets this to the same number).
pub const SHARD_COUNT_VAR: &str = "MADIFF_SHARD_COUNT";

impl Default for Shard {
    fn default() -> Self {
        Shard::WHOLE
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// The whole job list in one part.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// A checked shard: `count >= 1` and `index < count`.
    pub fn new(index: usize, count: usize) -> Result<Shard, String> {
        if count == 0 {
            return Err("the shard count must be at least 1".into());
        }
        if index >= count {
            return Err(format!(
                "shard index {index} is out of range for {count} shards (indices are 0-based: 0…{})",
                count - 1
            ));
        }
        Ok(Shard { index, count })
    }

    /// Parses `I/N` (0-based index `I` of `N` shards).
    pub fn parse(text: &str) -> Result<Shard, String> {
        let bad = || format!("`{text}` is not I/N (a 0-based shard index and the shard count, e.g. 0/4)");
        let (i, n) = text.trim().split_once('/').ok_or_else(bad)?;
        let i: usize = i.trim().parse().map_err(|_| bad())?;
        let n: usize = n.trim().parse().map_err(|_| bad())?;
        Shard::new(i, n).map_err(|e| format!("`{text}`: {e}"))
    }

    /// The shard a scheduler assigns, read through `var` (the process environment in practice):
    ///
    /// * Slurm job arrays: `SLURM_ARRAY_TASK_ID` minus `SLURM_ARRAY_TASK_MIN` (0 when unset) of
    ///   `SLURM_ARRAY_TASK_COUNT` (the array must be contiguous with step 1, e.g. `--array=0-3`);
    /// * Kubernetes Indexed Jobs: `JOB_COMPLETION_INDEX` of `count` (from `--shard-count`),
    ///   else of [`SHARD_COUNT_VAR`].
    ///
    /// `None` when neither scheduler's variables are set.
    pub fn from_env(
        var: impl Fn(&str) -> Option<String>,
        count: Option<usize>,
    ) -> Result<Option<Shard>, String> {
        let num = |name: &str| -> Result<Option<usize>, String> {
            match var(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse()
                    .map(Some)
                    .map_err(|_| format!("${name} = `{v}` is not a non-negative integer")),
            }
        };
        if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let n = match count {
                Some(n) => n,
                None => num("SLURM_ARRAY_TASK_COUNT")?.ok_or(
                    "$SLURM_ARRAY_TASK_ID is set but $SLURM_ARRAY_TASK_COUNT is not (pass --shard-count)",
                )?,
            };
            let index = id
                .checked_sub(min)
                .ok_or_else(|| format!("$SLURM_ARRAY_TASK_ID {id} is below $SLURM_ARRAY_TASK_MIN {min}"))?;
            return Shard::new(index, n)
                .map(Some)
                .map_err(|e| format!("Slurm array task {id} (min {min}, count {n}): {e}; use a contiguous array such as --array=0-{}", n.max(1) - 1));
        }
        if let Some(index) = num(K8S_INDEX_VAR)? {
            let n = match count {
                Some(n) => n,
                None => num(SHARD_COUNT_VAR)?.ok_or_else(|| {
                    format!("${K8S_INDEX_VAR} is set but the shard count is not: pass --shard-count or set ${SHARD_COUNT_VAR} to the Job's completions")
                })?,
            };
            return Shard::new(index, n).map(Some).map_err(|e| format!("${K8S_INDEX_VAR}: {e}"));
        }
        Ok(None)
    }

    /// Whether job `k` of the sorted job list is this shard's.
    pub fn owns(&self, k: usize) -> bool {
        k % self.count == self.index
    }

    /// The suffix of this shard's report name: empty for the whole list, else `-shard-I-of-N`.
    pub fn suffix(&self) -> String {
        if self.count == 1 {
            String::new()
        } else {
            format!("-shard-{}-of-{}", self.index, self.count)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn parses_and_checks_i_of_n() {
        assert_eq!(Shard::parse("1/4"), Ok(Shard { index: 1, count: 4 }));
        assert_eq!(Shard::parse(" 0 / 1 "), Ok(Shard::WHOLE));
        for bad in ["4/4", "0/0", "1", "a/2", "-1/2", "1/2/3", ""] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert!(Shard::parse("4/4").unwrap_err().contains("0-based"));
    }

    #[test]
    fn every_job_has_exactly_one_shard() {
        for n in 1..5 {
            for k in 0..20 {
                assert_eq!((0..n).filter(|&i| Shard { index: i, count: n }.owns(k)).count(), 1);
            }
        }
    }

    #[test]
    fn reads_slurm_and_kubernetes_variables() {
        let s = Shard::from_env(env(&[("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_COUNT", "4")]), None);
        assert_eq!(s, Ok(Some(Shard { index: 3, count: 4 })));
        let s = Shard::from_env(
            env(&[
                ("SLURM_ARRAY_TASK_ID", "4"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ]),
            None,
        );
        assert_eq!(s, Ok(Some(Shard { index: 3, count: 4 })));
        assert!(Shard::from_env(env(&[("SLURM_ARRAY_TASK_ID", "4"), ("SLURM_ARRAY_TASK_COUNT", "4")]), None)
            .is_err());
        assert!(Shard::from_env(env(&[("SLURM_ARRAY_TASK_ID", "1")]), None).is_err());
        let k = Shard::from_env(env(&[("JOB_COMPLETION_INDEX", "2"), ("MADIFF_SHARD_COUNT", "3")]), None);
        assert_eq!(k, Ok(Some(Shard { index: 2, count: 3 })));
        let k = Shard::from_env(env(&[("JOB_COMPLETION_INDEX", "2"), ("MADIFF_SHARD_COUNT", "3")]), Some(5));
        assert_eq!(k, Ok(Some(Shard { index: 2, count: 5 })));
        assert!(Shard::from_env(env(&[("JOB_COMPLETION_INDEX", "2")]), None)
            .unwrap_err()
            .contains("--shard-count"));
        assert!(Shard::from_env(env(&[("JOB_COMPLETION_INDEX", "x"), ("MADIFF_SHARD_COUNT", "3")]), None)
            .is_err());
        assert_eq!(Shard::from_env(env(&[]), None), Ok(None));
    }
}
