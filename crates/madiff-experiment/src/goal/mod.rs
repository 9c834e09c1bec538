//! The goal-detector stage: a small fully convolutional network, trained from scratch before
//! the model, that finds in the last observed frame where the hand is going.
//!
//! Every cell of its half-resolution map scores "the hand ends here"; a softmax over the cells
//! is trained by cross-entropy against a Gaussian around the clip's last future waypoint
//! (mapped into that frame). Each frame is one labelled example, but the detector's weights are
//! shared over every cell, so what it learns is a local pattern (the target's look), not a
//! position: that is what lets it generalise from a few hundred training frames, where a
//! regression of the goal's coordinates from pooled features memorises them.
//!
//! The stage, file by file:
//!
//! 1. [`detector`]: the network, with its own parameter store;
//! 2. `madiff_experiment::goal`: fitting it on the training clips (candidate initialisations, probe
//!    epochs), or loading `features.goal.weights`, and writing `goal.json` and
//!    `goal.safetensors`;
//! 3. [`annotate`](mod@annotate): [`annotate()`] stores its answer in each prepared clip
//!    (`Prepared::located_goal`), once per clip.
//!
//! The backbone (`crate::features::backbone`) or MobileNetV2 (`crate::features::pretrained`)
//! then appends those annotations to its map as [`crate::config::GOAL_CHANNELS`] channels; the
//! detector stays frozen while the model trains. It sees the feature source's frame, or that
//! frame averaged down to `features.goal.input_size`.

pub mod annotate;
pub mod detector;

pub use annotate::{annotate, annotated};
pub use detector::GoalDetector;
