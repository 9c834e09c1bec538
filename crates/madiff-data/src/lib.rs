//! Readers for the benchmarks' formats (pickle, npy, csv, json) and dataset adapters producing
//! [`Clip`]s.

pub mod clip;

pub use clip::{Canvas, Clip, FeatureRef, FrameSource, Hand, Homography};
