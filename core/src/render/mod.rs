//! Differentiable rendering of the fields: ray bounds, empty-space skipping, hierarchical sampling and
//! NeuS compositing.

pub mod neus;
pub mod occupancy;
pub mod sampler;
