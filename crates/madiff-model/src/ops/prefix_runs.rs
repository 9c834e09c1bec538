//! The row layout of a sampling batch whose copies share each clip's first frames.

/// The sequences of a sampling batch that shares each clip's first frames, held as rows:
/// `clips` prefixes of `prefix` rows, then `items` continuations of `rest` rows, continuation i
/// following prefix i mod `clips`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PrefixRuns {
    /// Clips (and prefixes).
    pub clips: usize,
    /// Rows per prefix (0: the continuations start from nothing).
    pub prefix: usize,
    /// Continuations (copies × clips).
    pub items: usize,
    /// Rows per continuation.
    pub rest: usize,
}

impl PrefixRuns {
    /// Rows of the layout.
    pub fn rows(&self) -> usize {
        self.prefixes() * self.prefix + self.items * self.rest
    }

    /// Prefixes held (none where they are empty).
    pub(crate) fn prefixes(&self) -> usize {
        match self.prefix {
            0 => 0,
            _ => self.clips,
        }
    }

    /// Whether the layout has `rows` rows and every continuation a prefix to follow.
    pub(crate) fn valid(&self, rows: usize) -> bool {
        self.rows() == rows && (self.prefix == 0 || (self.clips > 0 && self.items % self.clips == 0))
    }

    /// The row of the position `back` steps before row `r`'s in its sequence, if there is one
    /// (a continuation's first positions follow its clip's prefix).
    pub(crate) fn before(&self, r: usize, back: usize) -> Option<usize> {
        let past = self.prefixes() * self.prefix;
        if r < past {
            let (c, p) = (r / self.prefix, r % self.prefix);
            return (p >= back).then(|| c * self.prefix + p - back);
        }
        let (i, q) = ((r - past) / self.rest.max(1), (r - past) % self.rest.max(1));
        if q >= back {
            return Some(r - back);
        }
        // Before the continuation: the end of its clip's prefix, if long enough.
        let into = back - q;
        (self.prefixes() > 0 && into <= self.prefix)
            .then(|| (i % self.clips) * self.prefix + self.prefix - into)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_finds_the_rows_before_it_in_its_sequence() {
        let runs = PrefixRuns { clips: 2, prefix: 3, items: 4, rest: 2 };
        assert_eq!(runs.rows(), 14);
        assert!(runs.valid(14) && !runs.valid(13));
        // A prefix row sees its own prefix only.
        assert_eq!((runs.before(4, 1), runs.before(4, 2)), (Some(3), None));
        // Continuation 3 (clip 1) at its second row: itself, then clip 1's prefix end.
        let r = 6 + 3 * 2 + 1;
        assert_eq!(
            (runs.before(r, 0), runs.before(r, 1), runs.before(r, 2)),
            (Some(r), Some(r - 1), Some(5))
        );
        assert_eq!((runs.before(r, 4), runs.before(r, 5)), (Some(3), None));
        // Without prefixes a continuation starts from nothing.
        let none = PrefixRuns { clips: 2, prefix: 0, items: 4, rest: 2 };
        assert_eq!((none.rows(), none.before(1, 1), none.before(1, 2)), (8, Some(0), None));
        assert!(!PrefixRuns { clips: 3, prefix: 1, items: 4, rest: 2 }.valid(11));
    }
}
