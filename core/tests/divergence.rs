//! A diverging optimisation rolls back with warnings and, if it keeps diverging, ends with a clear
//! error instead of a garbage mesh.

mod common;
use common::synthetic_scan;

use fmov_core::reconstruct::{Progress, ReconstructError, reconstruct_known_poses};
use fmov_core::synth::SynthOptions;
use fmov_core::train::trainer::TrainConfig;
use std::sync::atomic::AtomicBool;

#[test]
fn non_finite_training_rolls_back_then_fails_cleanly() {
    let (_dir, scan) = synthetic_scan(
        "005_tomato_soup_can",
        &SynthOptions { frames: 8, seed: 4, width: 160, height: 120, focal: 154.0, ..Default::default() },
    );
    // A learning rate that turns the colour MLP into NaN at the first update, every time.
    let config = TrainConfig { steps: 50, rays_per_step: 128, lr_mlp: f32::NAN, ..TrainConfig::default() };
    let mut warnings = Vec::new();
    let result = reconstruct_known_poses(
        &scan,
        config,
        None,
        &mut |p| {
            if let Progress::Warning(w) = p {
                warnings.push(w);
            }
        },
        &AtomicBool::new(false),
    );
    assert!(matches!(result, Err(ReconstructError::Diverged { .. })), "{result:?}");
    let rollbacks = warnings.iter().filter(|w| w.contains("rolled back")).count();
    assert_eq!(rollbacks, 3, "{warnings:?}");
    let message = result.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(message.contains("diverged"), "{message}");
}
