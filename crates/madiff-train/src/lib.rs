//! Training, evaluation and prediction loops joining data, model and metrics.
