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
