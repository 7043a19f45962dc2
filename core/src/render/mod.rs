//! Differentiable rendering of the fields: rays, samplers and NeuS compositing.

pub mod neus;
