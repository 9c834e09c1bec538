//! Camera egomotion for MADiff: SIFT keypoints and descriptors, ratio-test matching, robust
//! homographies (normalised DLT, RANSAC, Levenberg-Marquardt on tightening inlier sets),
//! chaining into frame → canvas stacks, and frame/video input — in pure Rust.
//!
//! The pipeline mirrors the one behind the official motion files and
//! OCT's homographies: per consecutive pair, OpenCV-default SIFT on both frames, brute-force 2-NN
//! with Lowe's ratio 0.7 (frame k queries frame k−1), a RANSAC homography at 4 px mapping frame k
//! into frame k−1 (identity plus a flag on failure), chained to the first or last frame. Each
//! estimate also passes plausibility gates ([`gates`]) before it is accepted.
//!
//! Not in this crate: hand/object detection (masks are given as boxes), and writing `.npy`
//! files (the CLI does that). Library code never prints and never panics on bad input.

#![warn(missing_docs)]

pub mod blur;
pub mod buffers;
pub mod chain;
pub mod clip;
pub mod error;
pub mod frames;
pub mod gates;
pub mod homography;
pub mod image;
pub mod masks;
pub mod matching;
pub mod pair;
pub mod ransac;
pub mod sift;
pub mod synthetic;

pub use buffers::release_buffers;
pub use chain::{chain_to_canvas, reanchor, CanvasChoice};
pub use clip::{
    clip_homographies, clip_homographies_stream, clip_homographies_stream_masked, OnlineEstimator,
    PairCounts, PairReport,
};
pub use error::{GeometryError, Result};
pub use frames::FrameReader;
pub use gates::{Fill, Gate, PairGates};
pub use homography::{Homography, IDENTITY};
pub use image::GreyImage;
pub use masks::{load_clip_masks, load_pair_masks, FrameMasks, PairMasks};
pub use matching::{match_features, Match};
pub use pair::{estimate_images, estimate_pair, frame_features, PairFailure, PairParams, PairResult};
pub use ransac::{find_homography, find_homography_two_sided, find_homography_weighted, RansacParams};
pub use sift::{detect, detect_masked, Features, Keypoint, MaskBox, SiftParams};
