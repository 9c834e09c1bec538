//! # madiff-linalg
//!
//! The one [`Homography`] type with its maths ([`homography`]: apply, invert, compose, scale to
//! a unit corner), and small general square matrices ([`matrix`]: the 4×4 camera poses of the
//! dataset adapters).
//!
//! What it is for: the arithmetic that the readers, the egomotion estimator, the synthesiser and
//! the model's inputs share. What it is not: no estimation (`madiff-geometry` fits homographies),
//! no files.

#![warn(missing_docs)]

pub mod homography;
pub mod matrix;

pub use homography::{Homography, IDENTITY};
