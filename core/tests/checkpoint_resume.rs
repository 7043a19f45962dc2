//! A run stopped, checkpointed and resumed ends exactly where the uninterrupted run ends.

mod common;
use common::synthetic_scan;

use fmov_core::synth::SynthOptions;
use fmov_core::train::checkpoint;
use fmov_core::train::data::{RayFrame, TrainData};
use fmov_core::train::trainer::{TrainConfig, Trainer};
use std::sync::Arc;

#[test]
fn resumed_training_matches_uninterrupted_training() {
    let (dir, scan) = synthetic_scan(
        "005_tomato_soup_can",
        &SynthOptions { frames: 12, seed: 2, width: 160, height: 120, focal: 154.0, ..Default::default() },
    );
    let poses = scan.gt_poses().expect("poses").expect("present");
    let data = Arc::new(TrainData::load(&scan).expect("data"));
    let norm = data.normalisation(&poses).expect("normalisation");
    let frames: Vec<RayFrame> = poses.iter().map(|p| RayFrame::new(p, &norm)).collect();
    // Short, with an upsampling step after the checkpoint so that it is crossed on resume.
    let config = TrainConfig { steps: 60, rays_per_step: 256, upsample: vec![(40, 48, 48)], ..TrainConfig::default() };

    let mut straight = Trainer::new(config.clone(), data.clone(), frames.clone());
    for _ in 0..60 {
        straight.step();
    }

    let mut first = Trainer::new(config, data.clone(), frames.clone());
    for _ in 0..25 {
        first.step();
    }
    let path = dir.path().join("checkpoint.bin");
    checkpoint::save(&path, &first.state("test")).expect("save");
    drop(first);
    let state = checkpoint::load(&path).expect("load");
    assert_eq!((state.step, state.fingerprint.as_str()), (25, "test"));
    let mut resumed = Trainer::from_state(state, data, frames);
    for _ in 25..60 {
        resumed.step();
    }
    // Compared whole, but reported briefly (the grids are large).
    let differing = |a: &[f32], b: &[f32]| a.len() != b.len() || a.iter().zip(b).any(|(x, y)| x != y);
    assert!(!differing(&resumed.fields.sdf.data, &straight.fields.sdf.data), "SDF differs after resuming");
    assert!(!differing(&resumed.fields.colour.data, &straight.fields.colour.data), "colour grid differs");
    assert!(!differing(&resumed.fields.mlp.params, &straight.fields.mlp.params), "colour MLP differs");
    assert_eq!(resumed.fields.variance, straight.fields.variance);
}

#[test]
fn broken_checkpoints_are_reported() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("checkpoint.bin");
    std::fs::write(&path, b"FMOVCKP1garbage").expect("write");
    let err = checkpoint::load(&path).expect_err("garbage");
    assert!(err.to_string().contains("checkpoint.bin"), "{err}");
    std::fs::write(&path, b"something else entirely").expect("write");
    assert!(checkpoint::load(&path).is_err());
}
