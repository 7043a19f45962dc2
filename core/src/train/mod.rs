//! Optimisation: training data, Adam and its schedule, and the trainer (`step() -> StepStats`).

pub mod adam;
pub mod checkpoint;
pub mod data;
mod ray;
pub mod trainer;
