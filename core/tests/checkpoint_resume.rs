//! A run stopped, checkpointed and resumed ends exactly where the uninterrupted run ends.

mod common;
use common::synthetic_scan;

use fmov_core::matching::match_scan_builtin;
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

/// Pose-free training small enough for a test: few rays and steps, a checkpoint after every group.
fn tiny_pose_free() -> fmov_core::pose_free::PoseFreeConfig {
    let base = fmov_core::pose_free::PoseFreeConfig::default();
    fmov_core::pose_free::PoseFreeConfig {
        train: TrainConfig { rays_per_step: 192, ..base.train.clone() },
        match_loss: false,
        group_size: 2,
        first_steps: 30,
        steps_per_group: 8,
        recovery_steps: 10,
        final_steps: 10,
        checkpoint_every_s: 0.0,
        ..base
    }
}

/// Pose-free progressive training stopped between groups (cancelled, as a kill would stop it after
/// its last checkpoint) and run again continues from its checkpoint, across a shape reset, and ends
/// exactly where the uninterrupted run ends.
#[test]
fn pose_free_training_resumes_where_it_stopped() {
    use fmov_core::pose_free::{PoseFreeConfig, reconstruct_pose_free_resumable};
    use fmov_core::reconstruct::{Progress, ReconstructError};
    use std::sync::atomic::{AtomicBool, Ordering};

    let (dir, scan) = synthetic_scan(
        "005_tomato_soup_can",
        &SynthOptions { frames: 12, seed: 4, width: 160, height: 120, focal: 154.0, ..Default::default() },
    );
    let config = PoseFreeConfig {
        consolidate_every: 2,
        consolidate_steps: 6,
        // The synthetic object turns ~4 degrees a frame: a reset falls after the checkpoint.
        reset_degrees: 30.0,
        refine: false,
        ..tiny_pose_free()
    };
    let never = AtomicBool::new(false);
    let straight = reconstruct_pose_free_resumable(&scan, &config, None, None, &mut |_| {}, &never).expect("straight");

    let path = dir.path().join("checkpoint_pose_free.bin");
    let cancel = AtomicBool::new(false);
    let mut stop = |p: Progress| {
        if let Progress::Frames(f) = p
            && f.added >= 6
        {
            cancel.store(true, Ordering::Relaxed);
        }
    };
    let first = reconstruct_pose_free_resumable(&scan, &config, None, Some(&path), &mut stop, &cancel);
    assert!(matches!(first, Err(ReconstructError::Cancelled { .. })), "{first:?}");
    assert!(path.is_file() && path.with_extension("json").is_file(), "no checkpoint left by the stopped run");

    // A run to the end from the checkpoint at `path`, with the warnings it gave.
    let run_again = |config: &PoseFreeConfig| {
        let mut warnings = Vec::new();
        let mut collect = |p: Progress| {
            if let Progress::Warning(w) = p {
                warnings.push(w);
            }
        };
        let result = reconstruct_pose_free_resumable(&scan, config, None, Some(&path), &mut collect, &never);
        (result.expect("a run to the end"), warnings)
    };
    let (resumed, warnings) = run_again(&config);
    assert!(warnings.iter().any(|w| w.starts_with("resuming progressive training")), "{warnings:?}");
    assert!(
        !straight.resets.is_empty() && resumed.resets == straight.resets,
        "{:?} {:?}",
        resumed.resets,
        straight.resets
    );
    assert_eq!(resumed.virtual_frames.len(), straight.virtual_frames.len());
    for (a, b) in resumed.virtual_frames.iter().zip(&straight.virtual_frames) {
        assert_eq!(a.pose, b.pose, "frame {}: the resumed run ends elsewhere", a.frame);
    }
    assert!(!path.is_file(), "a finished run removes its checkpoint");

    // A checkpoint made with other settings is not used.
    let mut stop = |p: Progress| {
        if let Progress::Frames(f) = p
            && f.added >= 4
        {
            cancel.store(true, Ordering::Relaxed);
        }
    };
    cancel.store(false, Ordering::Relaxed);
    let _ = reconstruct_pose_free_resumable(&scan, &config, None, Some(&path), &mut stop, &cancel);
    let (_, warnings) = run_again(&PoseFreeConfig { steps_per_group: 9, ..config.clone() });
    assert!(warnings.iter().any(|w| w.contains("other settings or data")), "{warnings:?}");
}

/// A pose-free run stopped during the global refinement (after progressive training and EPnP) and
/// run again continues the refinement from its checkpoint, without training progressively again, and
/// ends with exactly the poses and mesh of the uninterrupted run.
#[test]
fn pose_free_refinement_resumes_where_it_stopped() {
    use fmov_core::pose_free::{PoseFreeConfig, reconstruct_pose_free_resumable};
    use fmov_core::reconstruct::{Progress, ReconstructError};
    use std::sync::atomic::{AtomicBool, Ordering};

    let (dir, scan) = synthetic_scan(
        "005_tomato_soup_can",
        &SynthOptions { frames: 8, seed: 5, width: 160, height: 120, focal: 154.0, ..Default::default() },
    );
    let base = tiny_pose_free();
    // With matches, so that the rotations are solved again (from measured pairs) once before the
    // stop and once after it: a resumed run must not solve the first again, and must solve the second.
    let config = PoseFreeConfig {
        refine_train: TrainConfig { rays_per_step: 192, steps: 24, ..base.refine_train.clone() },
        match_loss: true,
        match_interval: 3,
        pose_graph_again: vec![6, 16],
        // This tiny scan has no matches to bundle-adjust on, so no surface is fitted afresh either
        // (`tests/reconstruct_cli.rs` runs both); keep it short should that change.
        surface_fit: Some(TrainConfig {
            rays_per_step: 192,
            steps: 12,
            ..fmov_core::reconstruct::Preset::Fast.config()
        }),
        ..base
    };
    let never = AtomicBool::new(false);
    let matches = match_scan_builtin(&scan, 3, &mut |_, _| {}, &never).expect("matches");
    let solves = |warnings: &[String]| warnings.iter().filter(|w| w.starts_with("rotations solved again")).count();
    let mut straight_warnings = Vec::new();
    let mut note = |p: Progress| {
        if let Progress::Warning(w) = p {
            straight_warnings.push(w);
        }
    };
    let straight =
        reconstruct_pose_free_resumable(&scan, &config, Some(&matches), None, &mut note, &never).expect("straight");
    assert_eq!(solves(&straight_warnings), 3, "before the refinement and twice in it: {straight_warnings:?}");

    let path = dir.path().join("checkpoint_pose_free.bin");
    let cancel = AtomicBool::new(false);
    let mut refining = false;
    let mut refine_steps = 0;
    let mut stop = |p: Progress| match p {
        Progress::Phase(phase) => refining = phase == "global refinement",
        Progress::Step(_) if refining => {
            refine_steps += 1;
            if refine_steps == 10 {
                cancel.store(true, Ordering::Relaxed);
            }
        }
        _ => {}
    };
    let first = reconstruct_pose_free_resumable(&scan, &config, Some(&matches), Some(&path), &mut stop, &cancel);
    assert!(matches!(first, Err(ReconstructError::Cancelled { .. })), "{first:?}");
    assert_eq!(refine_steps, 10, "the run did not stop in the refinement");

    let mut phases = Vec::new();
    let mut warnings = Vec::new();
    let mut steps = 0;
    let mut collect = |p: Progress| match p {
        Progress::Phase(phase) => phases.push(phase),
        Progress::Warning(w) => warnings.push(w),
        Progress::Step(_) if phases.last() == Some(&"global refinement") => steps += 1,
        _ => {}
    };
    let resumed = reconstruct_pose_free_resumable(&scan, &config, Some(&matches), Some(&path), &mut collect, &never)
        .expect("a run to the end");
    assert!(warnings.iter().any(|w| w.starts_with("resuming the global refinement")), "{warnings:?}");
    assert_eq!(solves(&warnings), 1, "only the solve after the stop: {warnings:?}");
    assert!(!phases.contains(&"progressive training"), "trained progressively again: {phases:?}");
    assert!(!warnings.iter().any(|w| w.starts_with("resuming progressive")), "{warnings:?}");
    assert_eq!(steps, 24 - 10, "the resumed refinement's steps");
    assert_eq!(resumed.poses, straight.poses, "the resumed run ends elsewhere");
    assert_eq!(resumed.mesh.positions, straight.mesh.positions);
    assert_eq!(resumed.resets, straight.resets);
    assert_eq!(resumed.virtual_frames.len(), straight.virtual_frames.len());
    for (a, b) in resumed.virtual_frames.iter().zip(&straight.virtual_frames) {
        assert_eq!(a.pose, b.pose, "frame {}", a.frame);
    }
    let (a, b) = (resumed.frames.iter().map(|f| f.pnp_inliers), straight.frames.iter().map(|f| f.pnp_inliers));
    assert!(a.eq(b), "EPnP's inliers were not carried over");
    assert!(!path.is_file(), "a finished run removes its checkpoint");
}
