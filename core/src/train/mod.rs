//! Optimisation: training data, Adam and its schedule, and the trainer (`step() -> StepStats`).

pub mod adam;
pub mod checkpoint;
pub mod data;
pub mod mlp_poses;
pub mod pose;
mod ray;
pub mod trainer;
