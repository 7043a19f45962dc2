//! `fmov reconstruct SCAN --out OUT --poses gt`

use anyhow::{Context, Result};
use fmov_core::mesh::TriMesh;
use fmov_core::pose_free::PoseFreeConfig;
use fmov_core::reconstruct::{Preset, Progress, reconstruct_known_poses};
use fmov_core::scan::Scan;
use fmov_core::texturing::{PhotoFrames, texture_mesh};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PoseSource {
    /// The scan's ground-truth poses (gt/poses.json), held fixed: the known-pose upper bound.
    Gt,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PresetArg {
    Fast,
    Default,
    Quality,
}

impl PresetArg {
    fn preset(self) -> Preset {
        match self {
            PresetArg::Fast => Preset::Fast,
            PresetArg::Default => Preset::Default,
            PresetArg::Quality => Preset::Quality,
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct Args {
    pub(crate) scan: PathBuf,
    /// Output folder: mesh.ply, mesh.obj, poses.json, report.json.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Where the poses come from: without it, pose-free reconstruction (the method); `gt` holds the
    /// scan's ground-truth poses fixed (the known-pose upper bound).
    #[arg(long, value_enum)]
    pub(crate) poses: Option<PoseSource>,
    #[command(flatten)]
    pub(crate) method: crate::pose_free::MethodArgs,
    #[command(flatten)]
    pub(crate) output: crate::outputs::OutputArgs,
    #[arg(long, value_enum, default_value = "default")]
    pub(crate) preset: PresetArg,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Override the preset's number of optimisation steps.
    #[arg(long)]
    pub(crate) steps: Option<usize>,
    /// Print the step statistics every N steps (0: never).
    #[arg(long, default_value_t = 0)]
    pub(crate) log_every: usize,
    /// JSON file of training settings overriding the preset's (any subset of report.json's "settings").
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Pose-free: after each frame joins progressive training, append one JSON line to this file
    /// with every added frame's virtual pose at that moment, to follow where a run loses track
    /// (`tests/tools/trace_vs_gt.py` compares it with a scan's ground truth).
    #[arg(long)]
    pub(crate) trace_poses: Option<PathBuf>,
}

pub fn run(args: &Args) -> Result<ExitCode> {
    let start = Instant::now();
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build_global().context("setting the thread count")?;
    }
    let scan = Scan::open(&args.scan)?;
    if args.poses.is_none() {
        return run_pose_free(args, &scan, start);
    }
    let preset = args.preset.preset();
    let merged = with_overrides(serde_json::to_value(preset.config())?, args.config.as_deref())?;
    let mut config: fmov_core::train::trainer::TrainConfig =
        serde_json::from_value(merged).context("--config: not valid training settings")?;
    if let Some(steps) = args.steps {
        config.steps = steps.max(1);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new(config.steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:10} {bar:30} {pos}/{len} [{elapsed} < {eta}] {prefix}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    // Ctrl-C stops between steps and checkpoints, instead of killing the process mid-write.
    let cancel = std::sync::Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    // Only the first command of a process installs the handler (the demo runs one reconstruction).
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let mut on_progress = |p: Progress| match p {
        Progress::Phase(name) => bar.set_message(name),
        Progress::Step(s) => {
            bar.set_position(s.step as u64 + 1);
            if args.log_every > 0 && s.step % args.log_every == 0 {
                bar.suspend(|| {
                    eprintln!(
                        "step {:5}  loss {:.4}  rgb {:.4}  mask {:.4}  eik {:.4}  inv_s {:.1}  samples/ray {:.1} ({:.1} composited)  occupied {:.3}",
                        s.step,
                        s.loss,
                        s.colour_l1,
                        s.mask_bce,
                        s.eikonal,
                        s.inv_s,
                        s.samples as f32 / s.rays as f32,
                        s.composited as f32 / s.rays as f32,
                        s.occupied
                    )
                });
            }
            if s.step % 20 == 0 {
                bar.set_prefix(format!(
                    "loss {:.4} rgb {:.4} mask {:.4} eik {:.4} s {:.0}",
                    s.loss, s.colour_l1, s.mask_bce, s.eikonal, s.inv_s
                ));
            }
        }
        Progress::Warning(w) => bar.suspend(|| eprintln!("warning: {w}")),
        Progress::Frames(_) => {}
    };
    let checkpoint = args.out.join("checkpoint.bin");
    let result = reconstruct_known_poses(&scan, config.clone(), Some(&checkpoint), &mut on_progress, &cancel)?;
    bar.finish_and_clear();
    let frames = PhotoFrames { scan: &scan, poses: &result.poses };
    let bake =
        |mesh: &TriMesh, size: u32| Ok(texture_mesh(&result.fields, mesh, &result.normalisation, size, Some(&frames))?);
    let written =
        crate::outputs::write(&args.out, &args.output, result.mesh.clone(), Some(&bake), result.poses.clone())?;
    let wall_s = start.elapsed().as_secs_f64();
    write_report(
        args,
        "gt",
        serde_json::to_value(&config)?,
        wall_s,
        &result.mesh,
        &written,
        serde_json::json!({
            "phases": result.phases,
            "final": result.last,
            "samples_per_second": result.samples_per_second,
            "skipped_frames": result.skipped_frames,
            "normalisation": result.normalisation,
        }),
    )?;
    outln!(
        "reconstructed {} in {wall_s:.1} s: {} triangles, {:.2} M samples/s; wrote {}",
        args.scan.display(),
        result.mesh.triangles.len(),
        result.samples_per_second / 1e6,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Writes `OUT/report.json`: what every run reports (preset, settings, threads, wall time, mesh size,
/// unit and textured mesh) together with the keys of `method`, the mode's own.
fn write_report(
    args: &Args,
    poses: &str,
    settings: serde_json::Value,
    wall_s: f64,
    mesh: &TriMesh,
    written: &crate::outputs::Written,
    method: serde_json::Value,
) -> Result<()> {
    let mut report = serde_json::json!({
        "preset": format!("{:?}", args.preset).to_lowercase(),
        "poses": poses,
        "settings": settings,
        "threads": rayon::current_num_threads(),
        "wall_s": wall_s,
        "mesh": {"vertices": mesh.positions.len(), "triangles": mesh.triangles.len()},
        "unit": written.unit,
        "scale_applied": written.scale,
        "textured_mesh": written.textured,
        "texture_warning": written.texture_warning,
    });
    if let (Some(all), serde_json::Value::Object(own)) = (report.as_object_mut(), method) {
        all.extend(own);
    }
    let path = args.out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", path.display()))
}

/// `config` (as JSON) with the keys of the JSON file at `path` (any subset of the settings) written
/// over it; the caller reads the result back into its settings type.
fn with_overrides(config: serde_json::Value, path: Option<&std::path::Path>) -> Result<serde_json::Value> {
    let mut merged = config;
    if let Some(path) = path {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let overrides: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        merge(&mut merged, overrides);
    }
    Ok(merged)
}

/// Recursively overwrites `base` with the keys of `overrides`.
fn merge(base: &mut serde_json::Value, overrides: serde_json::Value) {
    match (base, overrides) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The pose-free method: progress per phase, outputs, and a diagnosis of frames that lost track.
fn run_pose_free(args: &Args, scan: &Scan, start: Instant) -> Result<ExitCode> {
    let method = args.method.apply(pose_free_preset(args.preset));
    let merged = with_overrides(serde_json::to_value(method)?, args.config.as_deref())?;
    let mut config: PoseFreeConfig =
        serde_json::from_value(merged).context("--config: not valid pose-free settings")?;
    if let Some(steps) = args.steps {
        config.steps_per_group = steps.max(1);
    }
    let mut trace = match &args.trace_poses {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("--trace-poses: creating {}", path.display()))?,
        )),
        None => None,
    };
    let cancel = std::sync::Arc::new(AtomicBool::new(false));
    let flag = cancel.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg:24} [{elapsed}] {prefix}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let mut on_progress = |p: Progress| match p {
        Progress::Phase(name) => {
            bar.suspend(|| eprintln!("== {name}"));
            bar.set_message(name);
        }
        Progress::Step(s) => {
            bar.tick();
            if args.log_every > 0 && s.step % args.log_every == 0 {
                bar.suspend(|| {
                    eprintln!(
                        "step {:5}  rgb {:.4}  mask {:.4}  eik {:.4}  match {:.2} px  inv_s {:.1}  samples/ray {:.1} ({:.1} composited)",
                        s.step,
                        s.colour_l1,
                        s.mask_bce,
                        s.eikonal,
                        s.match_px,
                        s.inv_s,
                        s.samples as f32 / s.rays as f32,
                        s.composited as f32 / s.rays as f32
                    )
                });
            }
            if s.step % 20 == 0 {
                bar.set_prefix(format!("step {} rgb {:.4} match {:.1} px", s.step, s.colour_l1, s.match_px));
            }
        }
        Progress::Warning(w) => bar.suspend(|| eprintln!("{w}")),
        Progress::Frames(f) => bar.suspend(|| {
            if let Some(file) = trace.as_mut()
                && let Err(e) = write_trace(file, &f)
            {
                eprintln!("--trace-poses: {e}; no more lines are written");
                trace = None;
            }
            eprintln!("frame {} of {}: colour {:.3}, match {:.1} px", f.added, f.total, f.colour_l1, f.match_px)
        }),
    };
    let (result, written) =
        crate::pose_free::run_and_write(scan, &config, None, &args.out, &args.output, &mut on_progress, &cancel)?;
    bar.finish_and_clear();
    let wall_s = start.elapsed().as_secs_f64();
    let lost = result.lost_frames();
    let held = result.held_frames();
    write_report(
        args,
        "pose-free",
        serde_json::to_value(&config)?,
        wall_s,
        &result.mesh,
        &written,
        serde_json::json!({
            "phases": result.phases,
            "final": result.last,
            "samples_per_second": result.samples_per_second,
            "skipped_frames": result.skipped_frames,
            "resets_after_frames": result.resets,
            "matches_used": result.matches_used,
            "lost_frames": lost,
            "held_frames": held,
            "blurred_surface": result.blurred_surface,
            "frames": result.frames,
        }),
    )?;
    let phases: Vec<String> = result.phases.iter().map(|p| format!("{} {:.0} s", p.phase, p.wall_s)).collect();
    outln!(
        "reconstructed {} without poses in {wall_s:.1} s ({}): {} triangles; wrote {}",
        args.scan.display(),
        phases.join(", "),
        result.mesh.triangles.len(),
        args.out.display()
    );
    if !held.is_empty() {
        eprintln!(
            "{} frames were trained with their poses held at constant velocity (fewer than {} matches to the frames before them, or a step that ran away): {}",
            held.len(),
            fmov_core::pose_free::MIN_MATCHES,
            ranges(&held)
        );
    }
    let estimated = result.frames.iter().filter(|f| f.silhouette_iou.is_some()).count().max(1);
    if !lost.is_empty() {
        eprintln!(
            "{} of {} frames lost track (their silhouette under the estimated pose leaves part of the mask uncovered, or does not match it): {}",
            lost.len(),
            estimated,
            ranges(&lost)
        );
        if lost.len() * 5 > estimated {
            eprintln!(
                "the reconstruction failed: too many frames lost track. Usual causes: too little texture for the matches, masks that miss the object, or motion too fast between frames; see report.json's \"frames\""
            );
            // The quality preset's steps a frame kept fast-turning boxes the default lost (README,
            // "other motions").
            let fast_turn_steps = Preset::Quality.pose_free_config().steps_per_group;
            if config.steps_per_group < fast_turn_steps {
                eprintln!(
                    "if the object is well textured and turns fast (several degrees a frame), give each frame more training: --steps {fast_turn_steps} (or --preset quality)"
                );
            }
            // So did adjusting progressive training's poses to the matches (README, "the bundle
            // adjustment during progressive training").
            if config.progressive_bundle_every == 0 && config.match_loss {
                eprintln!(
                    "or adjust progressive training's poses to the matches as it goes: --progressive-adjust (off by default)"
                );
            }
            return Ok(ExitCode::from(3));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The pose-free settings of a preset.
pub fn pose_free_preset(preset: PresetArg) -> PoseFreeConfig {
    preset.preset().pose_free_config()
}

/// "3-7, 12, 40-41" for sorted frame indices.
fn ranges(frames: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < frames.len() {
        let mut j = i;
        while j + 1 < frames.len() && frames[j + 1] == frames[j] + 1 {
            j += 1;
        }
        parts.push(if i == j { frames[i].to_string() } else { format!("{}-{}", frames[i], frames[j]) });
        i = j + 1;
    }
    parts.join(", ")
}

/// One line of `--trace-poses`: `{"added": N, "poses": [[frame, rotation (3x3, column-major),
/// translation], ...]}`, object (normalised units) -> ray camera, flushed so that a run stopped
/// part-way keeps what it traced.
fn write_trace(file: &mut impl std::io::Write, frames: &fmov_core::reconstruct::FramesProgress) -> std::io::Result<()> {
    let poses: Vec<_> = frames
        .virtual_poses
        .iter()
        .enumerate()
        .filter_map(|(f, pose)| {
            let pose = pose.as_ref()?;
            let rotation = pose.rotation.to_rotation_matrix();
            Some(serde_json::json!([f, rotation.matrix().as_slice(), pose.translation.vector.as_slice()]))
        })
        .collect();
    writeln!(file, "{}", serde_json::json!({ "added": frames.added, "poses": poses }))?;
    file.flush()
}
