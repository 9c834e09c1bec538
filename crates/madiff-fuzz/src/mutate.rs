//! A deterministic byte mutator: the same seed gives the same inputs on every machine, so a
//! case that fails in CI is reproduced by its target, seed and case number alone.

/// SplitMix64: a small, fast generator with a 64-bit state.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// A uniform integer in `0..n` (`0` when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// True with probability `1 / n`.
    pub fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }
}

/// Integers that sit on the edges parsers get wrong: zero, one, sign bits, type limits and
/// lengths that claim far more than any input holds.
const INTERESTING: [u64; 16] = [
    0,
    1,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0x8000,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    1 << 40,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    u64::MAX - 1,
];

/// Mutates byte strings: bit flips, byte sets, inserts and deletes, interesting integers (1,
/// 2, 4 or 8 bytes, either byte order), block copies, splices with another corpus entry and
/// truncations; `max_len` bounds the result.
#[derive(Clone, Debug)]
pub struct Mutator {
    rng: Rng,
    max_len: usize,
}

impl Mutator {
    /// A mutator drawing from `seed`, producing inputs of at most `max_len` bytes.
    pub fn new(seed: u64, max_len: usize) -> Self {
        Mutator { rng: Rng::new(seed), max_len }
    }

    /// The generator (to pick corpus entries with the same stream).
    pub fn rng(&mut self) -> &mut Rng {
        &mut self.rng
    }

    /// A mutant of `base`: one to eight stacked mutations; `other` is the splice partner.
    pub fn mutate(&mut self, base: &[u8], other: &[u8]) -> Vec<u8> {
        let mut v = base.to_vec();
        let rounds = 1 + self.rng.below(8);
        for _ in 0..rounds {
            self.once(&mut v, other);
        }
        v.truncate(self.max_len);
        v
    }

    fn once(&mut self, v: &mut Vec<u8>, other: &[u8]) {
        let r = &mut self.rng;
        match r.below(10) {
            0 if !v.is_empty() => {
                let i = r.below(v.len());
                v[i] ^= 1 << r.below(8);
            }
            1 if !v.is_empty() => {
                let i = r.below(v.len());
                v[i] = r.next_u64() as u8;
            }
            2 => {
                let i = r.below(v.len() + 1);
                let n = 1 + r.below(16);
                let b = r.next_u64() as u8;
                let fill: Vec<u8> = (0..n).map(|k| if k % 2 == 0 { b } else { r.next_u64() as u8 }).collect();
                v.splice(i..i, fill);
            }
            3 if !v.is_empty() => {
                let i = r.below(v.len());
                let n = (1 + r.below(32)).min(v.len() - i);
                v.drain(i..i + n);
            }
            4 if !v.is_empty() => {
                let x = INTERESTING[r.below(INTERESTING.len())];
                let width = [1usize, 2, 4, 8][r.below(4)];
                let bytes: Vec<u8> = if r.one_in(2) {
                    x.to_le_bytes()[..width].to_vec()
                } else {
                    x.to_be_bytes()[8 - width..].to_vec()
                };
                let i = r.below(v.len());
                for (k, b) in bytes.into_iter().enumerate() {
                    if let Some(slot) = v.get_mut(i + k) {
                        *slot = b;
                    }
                }
            }
            5 if !v.is_empty() => {
                // Copy a block of the input over another place (or insert it there).
                let from = r.below(v.len());
                let n = (1 + r.below(64)).min(v.len() - from);
                let block = v[from..from + n].to_vec();
                let to = r.below(v.len() + 1);
                if r.one_in(2) {
                    v.splice(to..to, block);
                } else {
                    let end = (to + n).min(v.len());
                    v.splice(to..end, block);
                }
            }
            6 if !other.is_empty() => {
                // Splice: our head with the other input's tail.
                let cut = r.below(v.len() + 1);
                let from = r.below(other.len());
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
            7 if !v.is_empty() => {
                let keep = r.below(v.len());
                v.truncate(keep);
            }
            8 if !v.is_empty() => {
                // Add a small delta to a byte (counts and lengths off by a few).
                let i = r.below(v.len());
                let d = (r.below(33) as i32 - 16) as i8;
                v[i] = v[i].wrapping_add(d as u8);
            }
            _ => {
                // An ASCII digit run or a text token: the text formats care about these.
                const TOKENS: [&[u8]; 14] = [
                    b"9999999999999999999999",
                    b"-1",
                    b"0",
                    b"nan",
                    b"inf",
                    b"1e308",
                    b"\"",
                    b",",
                    b"\n",
                    b"[",
                    b"{",
                    b"=",
                    b"\x00",
                    b"18446744073709551616",
                ];
                let t = TOKENS[r.below(TOKENS.len())];
                let i = r.below(v.len() + 1);
                v.splice(i..i, t.iter().copied());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_mutants() {
        let base = b"hello, world".to_vec();
        let (mut a, mut b) = (Mutator::new(7, 64), Mutator::new(7, 64));
        for _ in 0..100 {
            assert_eq!(a.mutate(&base, b"other"), b.mutate(&base, b"other"));
        }
        let mut c = Mutator::new(8, 64);
        let differ = (0..100).any(|_| a.mutate(&base, b"other") != c.mutate(&base, b"other"));
        assert!(differ);
    }

    #[test]
    fn mutants_respect_the_length_bound_and_change_the_input() {
        let base = vec![0u8; 100];
        let mut m = Mutator::new(1, 120);
        let mut changed = 0;
        for _ in 0..1000 {
            let v = m.mutate(&base, &[1, 2, 3]);
            assert!(v.len() <= 120);
            changed += (v != base) as usize;
        }
        assert!(changed > 900, "{changed}");
    }
}
