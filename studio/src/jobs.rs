//! Background work: mask tracking and reconstruction run on their own threads and report through a
//! channel the UI polls once per frame, so the UI thread never waits for the engine.

use fmov_core::eval::{EvalOptions, Metrics, evaluate_folder};
use fmov_core::interop::colmap::write_colmap;
use fmov_core::interop::images::{CameraSource, FrameSelection};
use fmov_core::interop::nerfstudio::write_transforms;
use fmov_core::interop::{detect_source, import_source};
use fmov_core::masks::Click;
use fmov_core::masks::propagate::masks_from_clicks;
use fmov_core::masks::segment::GraphCutSegmenter;
use fmov_core::masks::track::BuiltinTracker;
use fmov_core::matching::{MatchSet, match_scan_builtin};
use fmov_core::mesh::TriMesh;
use fmov_core::pose_free::{POSE_FREE_CHECKPOINT, reconstruct_pose_free_resumable};
use fmov_core::reconstruct::{FramesProgress, Preset, Progress, reconstruct_known_poses};
use fmov_core::scan::{Scan, write_poses_in};
use fmov_core::texturing::{PhotoFrames, TextureError, texture_mesh};
use fmov_core::train::trainer::StepStats;
use nalgebra::Isometry3;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};

/// What a job tells the UI.
#[derive(Debug)]
pub enum Event {
    /// `done` of `total` units of the current phase.
    Progress {
        done: usize,
        total: usize,
    },
    Phase(String),
    Step(StepStats),
    Warning(String),
    MasksDone(Result<String, String>),
    ReconstructionDone(Result<Box<Outcome>, String>),
    /// Pose-free training added frames: live poses (and sometimes a mesh preview).
    Frames(Box<FramesProgress>),
    /// The new scan folder, and the import's warnings.
    ImportDone(Result<(PathBuf, Vec<String>), String>),
}

/// A finished reconstruction, as the UI shows it.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub mesh: TriMesh,
    pub poses: Vec<Option<Isometry3<f64>>>,
    /// What pose-free training said of its frames (empty with known poses).
    pub diagnosis: Diagnosis,
    pub folder: PathBuf,
    pub wall_s: f64,
    /// Scored against the scan's ground truth, when it has one.
    pub metrics: Option<Metrics>,
}

/// How to reconstruct.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The method: poses from the frames and masks alone.
    PoseFree,
    /// The scan's ground-truth poses held fixed (when it has them).
    KnownPoses,
}

#[derive(Debug, Clone, Copy)]
pub struct ReconstructionRequest {
    pub mode: Mode,
    /// Training steps (known poses) or steps per added frame (pose-free); 0: the fast preset's.
    pub steps: usize,
}

/// A running job: its events and its cancel flag.
#[derive(Debug)]
pub struct Job {
    pub label: &'static str,
    events: Receiver<Event>,
    cancel: Arc<AtomicBool>,
    pause: Arc<AtomicBool>,
    finished: bool,
}

impl Job {
    fn spawn(label: &'static str, work: impl FnOnce(&Sender<Event>, &Controls) + Send + 'static) -> Self {
        let (tx, events) = channel();
        let controls = Controls { cancel: Arc::new(AtomicBool::new(false)), pause: Arc::new(AtomicBool::new(false)) };
        let (cancel, pause) = (controls.cancel.clone(), controls.pause.clone());
        std::thread::spawn(move || work(&tx, &controls));
        Self { label, events, cancel, pause, finished: false }
    }

    /// Pauses (or resumes) the job at its next step; cancelling also ends a pause.
    pub fn set_paused(&self, paused: bool) {
        self.pause.store(paused, Ordering::Relaxed);
    }

    pub fn paused(&self) -> bool {
        self.pause.load(Ordering::Relaxed)
    }

    /// Events that arrived since the last call (never blocks).
    pub fn poll(&mut self) -> Vec<Event> {
        let events: Vec<Event> = self.events.try_iter().collect();
        if events.iter().any(|e| matches!(e, Event::MasksDone(_) | Event::ReconstructionDone(_) | Event::ImportDone(_)))
        {
            self.finished = true;
        }
        events
    }

    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    pub fn finished(&self) -> bool {
        self.finished
    }
}

/// The flags the UI sets and a job's thread reads.
#[derive(Debug)]
struct Controls {
    cancel: Arc<AtomicBool>,
    pause: Arc<AtomicBool>,
}

impl Controls {
    /// Blocks while paused (the engine calls progress between steps, so this holds it there).
    fn wait_while_paused(&self) {
        while self.pause.load(Ordering::Relaxed) && !self.cancel.load(Ordering::Relaxed) {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
}

/// Segments `frame` from `clicks` and propagates the mask to the neighbouring keyframes (written into
/// the scan's masks/, earlier masks backed up first).
pub fn track_masks(scan: Scan, frame: usize, clicks: Vec<Click>) -> Job {
    Job::spawn("mask tracking", move |tx, controls| {
        let cancel = &*controls.cancel;
        let segmenter = GraphCutSegmenter::default();
        let tracker = BuiltinTracker::default();
        let mut progress = |done, total| {
            let _ = tx.send(Event::Progress { done, total });
        };
        let result = masks_from_clicks(&scan, frame, &clicks, &segmenter, &tracker, &mut progress, cancel)
            .map(|s| format!("{} masks written", s.written.len()))
            .map_err(|e| e.to_string());
        let _ = tx.send(Event::MasksDone(result));
    })
}

/// Makes a new scan folder `out` from an image folder, a video, a transforms.json dataset or a COLMAP
/// model. Images without EXIF get a 60-degree field-of-view guess, with a warning that says so.
pub fn import(source: PathBuf, out: PathBuf) -> Job {
    Job::spawn("import", move |tx, _controls| {
        let kind = detect_source(&source);
        let camera = CameraSource { camera: None, fov_deg: Some(60.0) };
        let result = import_source(&source, kind, &out, None, &camera, FrameSelection::default(), false)
            .map(|summary| (out.clone(), summary.warnings))
            .map_err(|e| e.to_string());
        let _ = tx.send(Event::ImportDone(result));
    })
}

/// The frames pose-free training lost track of (their poses are not trusted) and those whose poses it
/// held at constant velocity, kept beside the result as `frames.json` (the keys of `report.json`).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Diagnosis {
    pub lost_frames: Vec<usize>,
    pub held_frames: Vec<usize>,
    /// The refinement ended on a blurred surface: the poses are likely off even where no frame is
    /// lost (absent from files written before the check).
    #[serde(default)]
    pub blurred_surface: bool,
}

const DIAGNOSIS_FILE: &str = "frames.json";

impl Diagnosis {
    pub fn write(&self, folder: &std::path::Path) -> anyhow::Result<()> {
        let path = folder.join(DIAGNOSIS_FILE);
        std::fs::write(&path, serde_json::to_vec_pretty(self)?).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// The folder's diagnosis; none (nothing lost or held) when it has no readable one.
    pub fn read(folder: &std::path::Path) -> Self {
        std::fs::read(folder.join(DIAGNOSIS_FILE))
            .ok()
            .and_then(|bytes| serde_json::from_slice(&bytes).ok())
            .unwrap_or_default()
    }
}

/// A result folder the studio wrote before (mesh.glb + poses.json, and metrics.json when it was
/// scored), for reopening a project.
pub fn load_outcome(folder: &std::path::Path, frames: usize) -> Option<Outcome> {
    let mut mesh = TriMesh::load(&folder.join("mesh.glb")).ok()?;
    mesh.unit = fmov_core::scan::read_poses_unit(&folder.join("poses.json")).ok().flatten();
    let poses = fmov_core::scan::read_poses(&folder.join("poses.json")).ok()?;
    let metrics = Metrics::read(folder);
    let diagnosis = Diagnosis::read(folder);
    (poses.len() == frames).then(|| Outcome {
        mesh,
        poses,
        diagnosis,
        folder: folder.to_path_buf(),
        wall_s: 0.0,
        metrics,
    })
}

/// Reconstructs `scan` and writes mesh.glb / mesh.ply / poses.json into `folder`.
pub fn reconstruct(scan: Scan, request: ReconstructionRequest, folder: PathBuf) -> Job {
    Job::spawn("reconstruction", move |tx, controls| {
        let t0 = std::time::Instant::now();
        let result = run_reconstruction(&scan, request, &folder, tx, controls).map(|(mesh, poses, diagnosis)| {
            let wall_s = t0.elapsed().as_secs_f64();
            let metrics = scan.gt_poses_path().and_then(|_| {
                let _ = tx.send(Event::Phase("scoring against the ground truth".into()));
                let options = EvalOptions { samples: 20_000, ..EvalOptions::default() };
                // Kept next to the result, so a reopened project shows them again.
                evaluate_folder(&scan, &folder, &options)
                    .and_then(|m| m.write(&folder).map(|_| m))
                    .map_err(|e| {
                        let _ = tx.send(Event::Warning(format!("no metrics: {e}")));
                    })
                    .ok()
            });
            Box::new(Outcome { mesh, poses, diagnosis, folder: folder.clone(), wall_s, metrics })
        });
        let _ = tx.send(Event::ReconstructionDone(result.map_err(|e| format!("{e:#}"))));
    })
}

type Meshed = (TriMesh, Vec<Option<Isometry3<f64>>>, Diagnosis);

/// The texture size of the studio's textured mesh.
const TEXTURE_SIZE: u32 = 2048;

/// Writes the textured mesh (GLB and OBJ + MTL + PNG) into the result folder; a failure is a warning.
fn bake(textured: Result<TriMesh, TextureError>, folder: &std::path::Path, tx: &Sender<Event>) {
    let written = textured.map_err(|e| e.to_string()).and_then(|t| {
        t.save(&folder.join("mesh_textured.glb"))
            .and_then(|()| t.save(&folder.join("mesh_textured.obj")))
            .map_err(|e| e.to_string())
    });
    if let Err(e) = written {
        let _ = tx.send(Event::Warning(format!("no textured mesh: {e}")));
    }
}

/// Writes the result's poses for other tools into `dir`: nerfstudio's transforms.json or a COLMAP model.
pub fn export_poses(scan: &Scan, outcome: &Outcome, colmap: bool, dir: &std::path::Path) -> Result<String, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let unit = outcome.mesh.unit.unwrap_or(fmov_core::mesh::LengthUnit::Arbitrary);
    if colmap {
        write_colmap(scan, &outcome.poses, &outcome.mesh, unit, dir)
            .map(|s| format!("exported a COLMAP model ({} images, {} points) to {}", s.images, s.points, dir.display()))
            .map_err(|e| e.to_string())
    } else {
        write_transforms(scan, &outcome.poses, unit, dir)
            .map(|n| format!("exported transforms.json ({n} frames) to {}", dir.display()))
            .map_err(|e| e.to_string())
    }
}

fn run_reconstruction(
    scan: &Scan,
    request: ReconstructionRequest,
    folder: &std::path::Path,
    tx: &Sender<Event>,
    controls: &Controls,
) -> anyhow::Result<Meshed> {
    let cancel = &*controls.cancel;
    // Known-pose training and the global refinement have a fixed number of steps: report them as
    // progress (for the ETA). Progressive training reports frames added instead.
    let total_steps = match request.mode {
        Mode::KnownPoses => Some(if request.steps > 0 { request.steps } else { Preset::Fast.config().steps }),
        Mode::PoseFree => None,
    };
    let mut pose_free_config = Preset::Fast.pose_free_config();
    if request.steps > 0 {
        pose_free_config.steps_per_group = request.steps;
    }
    let refine_steps = pose_free_config.refine_train.steps;
    let fit_steps = pose_free_config.surface_fit.as_ref().map(|c| c.steps);
    // Pose-free phases with a known number of steps: the refinement and the surface fit after it.
    let mut phase_steps = None;
    let mut progress = |p: Progress| {
        controls.wait_while_paused();
        if let Progress::Phase(name) = &p {
            phase_steps = match *name {
                "global refinement" => Some(refine_steps),
                "surface fit" => fit_steps,
                _ => None,
            };
        }
        let total = phase_steps.or(total_steps);
        if let (Progress::Step(s), Some(total)) = (&p, total) {
            let _ = tx.send(Event::Progress { done: s.step + 1, total });
        }
        let _ = tx.send(match p {
            Progress::Phase(name) => Event::Phase(name.to_string()),
            Progress::Step(s) => Event::Step(s),
            Progress::Warning(w) => Event::Warning(w),
            Progress::Frames(f) => Event::Frames(f),
        });
    };
    std::fs::create_dir_all(folder)?;
    let (mesh, poses, diagnosis) = match request.mode {
        Mode::KnownPoses => {
            let mut config = Preset::Fast.config();
            if request.steps > 0 {
                config.steps = request.steps;
            }
            let checkpoint = folder.join("checkpoint.bin");
            let r = reconstruct_known_poses(scan, config, Some(&checkpoint), &mut progress, cancel)?;
            let _ = tx.send(Event::Phase("baking the texture".into()));
            let frames = PhotoFrames { scan, poses: &r.poses };
            bake(texture_mesh(&r.fields, &r.mesh, &r.normalisation, TEXTURE_SIZE, Some(&frames)), folder, tx);
            (r.mesh, r.poses, Diagnosis::default())
        }
        Mode::PoseFree => {
            let config = pose_free_config;
            let matches = load_or_match(scan, config.match_interval, tx, cancel)?;
            let checkpoint = folder.join(POSE_FREE_CHECKPOINT);
            let r = reconstruct_pose_free_resumable(
                scan,
                &config,
                Some(&matches),
                Some(&checkpoint),
                &mut progress,
                cancel,
            )?;
            let _ = tx.send(Event::Phase("baking the texture".into()));
            let trusted = r.trusted_poses();
            let frames = PhotoFrames { scan, poses: &trusted };
            bake(texture_mesh(&r.fields, &r.mesh, &r.normalisation, TEXTURE_SIZE, Some(&frames)), folder, tx);
            let diagnosis = Diagnosis {
                lost_frames: r.lost_frames(),
                held_frames: r.held_frames(),
                blurred_surface: r.blurred_surface,
            };
            (r.mesh, r.poses, diagnosis)
        }
    };
    Metrics::discard(folder)?;
    mesh.save(&folder.join("mesh.glb"))?;
    mesh.save(&folder.join("mesh.ply"))?;
    write_poses_in(&folder.join("poses.json"), &poses, mesh.unit)?;
    diagnosis.write(folder)?;
    Ok((mesh, poses, diagnosis))
}

/// The scan's matches, or the built-in matcher's (kept in the scan, as `fmov matches` would).
fn load_or_match(scan: &Scan, interval: usize, tx: &Sender<Event>, cancel: &AtomicBool) -> anyhow::Result<MatchSet> {
    if let Some(set) = MatchSet::read(scan)? {
        return Ok(set);
    }
    let _ = tx.send(Event::Phase("matching frames".into()));
    let mut progress = |done, total| {
        let _ = tx.send(Event::Progress { done, total });
    };
    let set = match_scan_builtin(scan, interval, &mut progress, cancel)?;
    set.write(&scan.root.join(fmov_core::matching::MATCHES_FILE))?;
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::Diagnosis;

    #[test]
    fn a_diagnosis_is_kept_beside_the_result_and_read_back() -> anyhow::Result<()> {
        let dir = tempfile::tempdir()?;
        let written = Diagnosis { lost_frames: vec![3, 4], held_frames: vec![7], blurred_surface: true };
        written.write(dir.path())?;
        assert_eq!(Diagnosis::read(dir.path()), written);
        // A file from before the sharpness check: nothing blurred, the frames as they were.
        std::fs::write(dir.path().join("frames.json"), r#"{"lost_frames": [5], "held_frames": []}"#)?;
        let old = Diagnosis::read(dir.path());
        assert_eq!((old.lost_frames, old.blurred_surface), (vec![5], false));
        Ok(())
    }
}
