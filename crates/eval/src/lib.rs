//! Evaluation metrics and runners comparing the fusion pipeline against simulated ground truth.

pub mod metrics;
