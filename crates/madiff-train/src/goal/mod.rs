//! Fitting the goal detector (`madiff_experiment::goal`) before the model trains: candidate
//! initialisations judged by probe epochs, then training on the training clips (or loading
//! `features.goal.weights`), measured on both splits and written as `goal.json` and
//! `goal.safetensors`.
//!
//! | file | job |
//! |---|---|
//! | fitting the network on the training clips | [`training`] |
//! | the stage of a run: fit or load, measure, write | [`stage`] |

pub mod stage;
pub mod training;

pub use stage::{fit, load_weights, save_weights, GoalReport, GOAL_CONFIG_KEY};
pub use training::{goal_error, train_detector, DetectorRun};
