#!/usr/bin/env bash
# The bounded fuzz run CI does: every reader of outside bytes (crates/madiff-fuzz) on its seeds,
# its kept regression inputs and MADIFF_FUZZ_CASES seeded mutants per target, on the stable
# toolchain. A panic, a case slower than 2 s or one holding more than 256 MiB fails the run;
# the failing inputs are written under $MADIFF_FUZZ_OUT (default target/madiff-fuzz-findings).
#
#   scripts/ci-fuzz.sh                      # the CI size (MADIFF_FUZZ_CASES=100000 per target)
#   MADIFF_FUZZ_CASES=1000000 scripts/ci-fuzz.sh    # a longer run
#   MADIFF_FUZZ_SEED=7 scripts/ci-fuzz.sh          # another mutation stream
#   MADIFF_FUZZ_TARGET=pickle scripts/ci-fuzz.sh   # one target
set -euo pipefail
cd "$(dirname "$0")/.."
export MADIFF_FUZZ_CASES="${MADIFF_FUZZ_CASES:-100000}"
export MADIFF_FUZZ_OUT="${MADIFF_FUZZ_OUT:-$PWD/target/madiff-fuzz-findings}"
echo "fuzz: ${MADIFF_FUZZ_CASES} mutants per target, seed ${MADIFF_FUZZ_SEED:-default}, findings to ${MADIFF_FUZZ_OUT}"
# `--workspace --test fuzz` (madiff-fuzz's targets and madiff-data's property tests, both named
# `fuzz`) builds under the workspace's feature set, so it reuses what `cargo test --workspace`
# built; `-p madiff-fuzz` alone would resolve other features and build most dependencies again.
exec cargo test --workspace --test fuzz -- --nocapture --test-threads="${MADIFF_FUZZ_THREADS:-2}"
