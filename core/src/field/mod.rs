//! The learnable fields: an SDF and a colour field inside the unit sphere, on voxel grids with a tiny
//! MLP for colour. Forward and backward passes are written by hand; every gradient is checked against
//! finite differences in the tests beside it.

pub mod fields;
pub mod grid;
pub mod mlp;
