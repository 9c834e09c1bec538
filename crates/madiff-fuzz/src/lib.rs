//! Fuzz targets for every reader of outside bytes — pickles, `.npy`, safetensors checkpoints,
//! official `.pth.tar` zips, legacy `torch.save` files, CSV, the EPIC and OCT label files,
//! PNG/JPEG frames and experiment TOML — and the two ways they run:
//!
//! - a bounded, seeded mutation loop on the stable toolchain ([`harness`]), run by this crate's
//!   tests and by `scripts/ci-fuzz.sh`, seeded from the repository's fixtures ([`corpus`]);
//! - libFuzzer through `cargo fuzz` (the `fuzz/` folder), calling the same [`targets`].
//!
//! Inputs that once made a reader fail are kept under `crates/madiff-fuzz/regressions/<target>/`
//! and replayed by the tests. See `docs/fuzzing.md`.

#![warn(missing_docs)]

pub mod alloc;
pub mod corpus;
pub mod harness;
pub mod mutate;
pub mod targets;

pub use harness::{Finding, Options, Problem, Report};
pub use targets::{Target, TARGETS};
