//! Checkpoints of the trainer: a small JSON header (settings, step, sizes) and the raw little-endian
//! f32 arrays of the fields and their Adam states. Written to a temporary file and renamed, so a kill
//! mid-write never leaves a broken checkpoint.

use super::adam::Adam;
use super::trainer::TrainConfig;
use crate::field::fields::Fields;
use crate::field::grid::Grid;
use crate::field::mlp::Mlp;
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Path, PathBuf};
use thiserror::Error;

const MAGIC: &[u8; 8] = b"FMOVCKP1";

#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: not an fmov checkpoint or from another version ({reason}); delete it to start afresh", path.display())]
    Invalid { path: PathBuf, reason: String },
}

#[derive(Debug, Serialize, Deserialize)]
struct Header {
    step: usize,
    lr_scale: f32,
    config: TrainConfig,
    /// Identifies the data the checkpoint was trained on.
    fingerprint: String,
    variance: f32,
    sdf: (usize, usize),
    colour: (usize, usize),
    mlp_sizes: Vec<usize>,
    adam_steps: [u32; 4],
    occupancy_cells: usize,
}

/// Everything needed to continue training exactly where it stopped.
#[derive(Debug, Clone)]
pub struct TrainerState {
    pub step: usize,
    pub lr_scale: f32,
    pub config: TrainConfig,
    pub fingerprint: String,
    pub fields: Fields,
    /// SDF, colour grid, colour MLP, variance.
    pub adam: [Adam; 4],
    /// Empty-space skipping as it stood (it is refreshed every few steps, so it is state too).
    pub occupancy_cells: usize,
    pub occupancy: Vec<bool>,
}

pub fn save(path: &Path, state: &TrainerState) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io { path: path.to_path_buf(), source };
    let header = Header {
        step: state.step,
        lr_scale: state.lr_scale,
        config: state.config.clone(),
        fingerprint: state.fingerprint.clone(),
        variance: state.fields.variance,
        sdf: (state.fields.sdf.res, state.fields.sdf.channels),
        colour: (state.fields.colour.res, state.fields.colour.channels),
        mlp_sizes: state.fields.mlp.sizes.clone(),
        adam_steps: [0, 1, 2, 3].map(|i| state.adam[i].step),
        occupancy_cells: state.occupancy_cells,
    };
    let json = serde_json::to_vec(&header).map_err(|e| io(std::io::Error::other(e)))?;
    crate::atomic_file::write_with(path, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&(json.len() as u64).to_le_bytes())?;
        w.write_all(&json)?;
        let f = &state.fields;
        let mut arrays: Vec<&[f32]> = vec![&f.sdf.data, &f.colour.data, &f.mlp.params];
        for a in &state.adam {
            arrays.push(&a.m);
            arrays.push(&a.v);
        }
        for array in arrays {
            for v in array {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        let bits: Vec<u8> = state.occupancy.iter().map(|&b| u8::from(b)).collect();
        w.write_all(&bits)
    })
    .map_err(io)
}

pub fn load(path: &Path) -> Result<TrainerState, CheckpointError> {
    let io = |source| CheckpointError::Io { path: path.to_path_buf(), source };
    let invalid = |reason: String| CheckpointError::Invalid { path: path.to_path_buf(), reason };
    let mut r = std::io::BufReader::new(std::fs::File::open(path).map_err(io)?);
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic).map_err(|e| invalid(e.to_string()))?;
    if &magic != MAGIC {
        return Err(invalid("wrong magic".into()));
    }
    let mut len = [0u8; 8];
    r.read_exact(&mut len).map_err(|e| invalid(e.to_string()))?;
    let len = u64::from_le_bytes(len) as usize;
    if len > 1 << 24 {
        return Err(invalid(format!("header of {len} bytes")));
    }
    let mut json = vec![0u8; len];
    r.read_exact(&mut json).map_err(|e| invalid(e.to_string()))?;
    let h: Header = serde_json::from_slice(&json).map_err(|e| invalid(e.to_string()))?;
    let mut read = |n: usize| -> Result<Vec<f32>, CheckpointError> {
        let mut bytes = vec![0u8; n * 4];
        r.read_exact(&mut bytes).map_err(|e| invalid(format!("truncated: {e}")))?;
        Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    };
    let grid_len = |(res, ch): (usize, usize)| res * res * res * ch;
    let mlp_len: usize = h.mlp_sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum();
    let sizes = [grid_len(h.sdf), grid_len(h.colour), mlp_len, 1];
    let sdf = Grid { res: h.sdf.0, channels: h.sdf.1, data: read(sizes[0])? };
    let colour = Grid { res: h.colour.0, channels: h.colour.1, data: read(sizes[1])? };
    let mlp = Mlp { sizes: h.mlp_sizes.clone(), params: read(sizes[2])? };
    let mut adam = Vec::new();
    for (i, &n) in sizes.iter().enumerate() {
        let mut a = Adam::new(0);
        a.m = read(n)?;
        a.v = read(n)?;
        a.step = h.adam_steps[i];
        adam.push(a);
    }
    let adam: [Adam; 4] = adam.try_into().map_err(|_| invalid("optimiser state".into()))?;
    let cells = h.occupancy_cells;
    let mut bits = vec![0u8; cells * cells * cells];
    r.read_exact(&mut bits).map_err(|e| invalid(format!("truncated: {e}")))?;
    let view_dependent = h.config.fields.view_dependent;
    Ok(TrainerState {
        step: h.step,
        lr_scale: h.lr_scale,
        config: h.config,
        fingerprint: h.fingerprint,
        fields: Fields { sdf, colour, mlp, variance: h.variance, view_dependent },
        adam,
        occupancy_cells: cells,
        occupancy: bits.into_iter().map(|b| b != 0).collect(),
    })
}
