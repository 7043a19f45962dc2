//! Field forward + backward throughput: whole trainer steps (ray drawing, sampling, NeuS rendering,
//! all losses, hand-written backward, Adam) on the bundled demo scan, known poses.
//!
//! `cargo bench -p fmov-core --bench trainer` prints divan's timing per step; samples per second is
//! that divided into the samples a step renders (printed first).

use fmov_core::scan::Scan;
use fmov_core::train::data::{RayFrame, TrainData};
use fmov_core::train::trainer::{TrainConfig, Trainer};
use std::sync::Arc;

fn main() {
    divan::main();
}

fn trainer_at(step_res: usize) -> Trainer {
    let scan =
        Scan::open(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/demo_scan")).expect("demo scan");
    let poses = scan.gt_poses().expect("poses").expect("present");
    let data = TrainData::load(&scan).expect("data");
    let norm = data.normalisation(&poses).expect("normalisation");
    let frames = poses.iter().map(|p| RayFrame::new(p, &norm)).collect();
    let mut config = TrainConfig { steps: 1000, upsample: vec![(0, step_res, 96)], ..TrainConfig::default() };
    config.fields.sdf_res = step_res;
    let mut trainer = Trainer::new(config, Arc::new(data), frames);
    // Warm up past the first steps so the surface, occupancy and buffers are in their steady state.
    let mut samples = 0;
    for _ in 0..150 {
        samples = trainer.step().samples;
    }
    eprintln!("SDF grid {step_res}^3: {samples} samples in the last step of {} rays", trainer.config.rays_per_step);
    trainer
}

#[divan::bench(args = [64, 128], sample_count = 20)]
fn step(bencher: divan::Bencher, res: usize) {
    let mut trainer = trainer_at(res);
    bencher.bench_local(|| trainer.step());
}

/// The colour MLP alone (14 -> 32 -> 3, as the trainer builds it): forward and backward of one ray's
/// worth of samples, batched as `render_samples` runs them.
#[divan::bench(args = [64], sample_count = 50)]
fn colour_mlp_ray(bencher: divan::Bencher, rows: usize) {
    use fmov_core::field::mlp::{Mlp, MlpBatch};
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mlp = Mlp::new(&[14, 32, 3], 0.0, &mut rng);
    let mut batch = MlpBatch::default();
    let mut grad = vec![0.0; mlp.params.len()];
    let inputs: Vec<f32> = (0..rows * 14).map(|k| (k as f32 * 0.3).sin()).collect();
    bencher.bench_local(|| {
        batch.resize(&mlp, rows);
        for (j, x) in inputs.chunks_exact(14).enumerate() {
            batch.set_input(j, x);
        }
        mlp.forward_batch(&mut batch);
        for j in 0..rows {
            batch.set_d_output(j, &[0.1, -0.2, 0.3]);
        }
        mlp.backward_batch(&mut batch, &mut grad);
        divan::black_box(&grad);
    });
}

/// The same ray's samples through the per-sample passes (what texture baking uses), for comparison.
#[divan::bench(args = [64], sample_count = 50)]
fn colour_mlp_per_sample(bencher: divan::Bencher, rows: usize) {
    use fmov_core::field::mlp::Mlp;
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mlp = Mlp::new(&[14, 32, 3], 0.0, &mut rng);
    let mut scratch: Vec<_> = (0..rows).map(|_| mlp.scratch()).collect();
    let mut grad = vec![0.0; mlp.params.len()];
    let mut d_input = [0.0; 14];
    let inputs: Vec<f32> = (0..rows * 14).map(|k| (k as f32 * 0.3).sin()).collect();
    bencher.bench_local(|| {
        for (x, s) in inputs.chunks_exact(14).zip(scratch.iter_mut()) {
            mlp.forward(x, s);
        }
        for s in scratch.iter_mut() {
            mlp.backward(s, &[0.1, -0.2, 0.3], &mut grad, &mut d_input);
        }
        divan::black_box(&grad);
    });
}
