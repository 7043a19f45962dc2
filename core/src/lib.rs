//! fmov-core: the headless engine of fmov.
//!
//! Data flows one way: scan folder -> (masks, matches) -> optimiser -> mesh + poses -> export / eval.
//! This crate knows nothing of any UI; the CLI (`fmov`) and the studio both drive it.

pub mod atomic_file;
pub mod camera;
pub mod eval;
pub mod field;
pub mod geometry;
pub mod interop;
pub mod masks;
pub mod matching;
pub mod mesh;
pub mod metric_scale;
pub mod pnp;
pub mod pose_free;
pub mod pose_mlp;
pub mod reconstruct;
pub mod render;
pub mod scan;
pub mod synth;
pub mod texturing;
pub mod train;
pub mod virtual_camera;
