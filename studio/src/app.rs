//! The studio's state and screens: scan panel, frame view with mask clicks, timeline, reconstruction.

use crate::capture::{Capture, CaptureEvent, SourceFactory, Webcam};
use crate::jobs::{self, Event, Job, Mode, Outcome, ReconstructionRequest};
use crate::timeline::{FrameState, MaskState, PoseState};
use crate::view3d::{Orbit, Scene};
use eframe::egui;
use fmov_core::masks::Click;
use fmov_core::masks::propagate::Keyframes;
use fmov_core::mesh::TriMesh;
use fmov_core::scan::Scan;
use std::path::{Path, PathBuf};

/// Where the studio keeps its results inside a scan folder.
pub const STUDIO_FOLDER: &str = "studio";

/// The frame and mask shown in the frame view, as textures.
struct FrameTextures {
    frame: usize,
    /// Bumped whenever masks change on disk, so the overlay is reloaded.
    masks_version: u64,
    image: egui::TextureHandle,
    mask: Option<egui::TextureHandle>,
}

pub struct StudioApp {
    scan_path: PathBuf,
    /// The opened scan, or why it could not be opened.
    scan: Result<Scan, String>,
    keyframes: Keyframes,
    frame: usize,
    textures: Option<FrameTextures>,
    masks_version: u64,
    states: Vec<FrameState>,
    job: Option<Job>,
    progress: Option<(usize, usize)>,
    /// The settings as last written to `SCAN/studio/settings.json`, and when.
    saved_settings: Option<crate::settings::Settings>,
    settings_saved_at: std::time::Instant,
    /// Steps already done when this phase's progress began (a run resumed from a checkpoint): the
    /// ETA counts only the steps this run has timed.
    progress_from: usize,
    phase: String,
    phase_started: std::time::Instant,
    thumbnails: Vec<Option<egui::TextureHandle>>,
    losses: Vec<[f64; 2]>,
    steps: usize,
    mode: Mode,
    result: Option<Outcome>,
    /// Status lines, newest last (errors and warnings included).
    log: Vec<String>,
    playing: bool,
    scene: Option<Scene>,
    /// The last shape progressive training sent (normalised units).
    preview_mesh: Option<TriMesh>,
    orbit: Orbit,
    /// The 3D view draws with wgpu (its resources are installed in the renderer).
    gpu_view: bool,
    tab: Tab,
    /// Frame view zoom (1: the frame fits) and pan, in screen points.
    zoom: f32,
    pan: egui::Vec2,
    capture: Option<Capture>,
    capture_preview: Option<egui::TextureHandle>,
    /// The webcams found by the last search, or why the search failed.
    webcams: Option<Result<Vec<(u32, String)>, String>>,
}

/// What the central area shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    Frame,
    View3d,
    Capture,
}

impl std::fmt::Debug for StudioApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StudioApp").field("scan_path", &self.scan_path).field("frame", &self.frame).finish()
    }
}

impl StudioApp {
    /// Opens the scan folder at `path`; a folder that is not a scan shows why, and nothing is lost.
    pub fn open(path: PathBuf) -> Self {
        let scan = Scan::open(&path).map_err(|e| e.to_string());
        let keyframes = scan.as_ref().ok().and_then(|s| Keyframes::read(s).ok()).unwrap_or_default();
        let has_gt = scan.as_ref().is_ok_and(|s| s.gt_poses_path().is_some());
        let mut app = Self {
            scan_path: path,
            scan,
            keyframes,
            frame: 0,
            textures: None,
            masks_version: 0,
            states: Vec::new(),
            job: None,
            progress: None,
            saved_settings: None,
            settings_saved_at: std::time::Instant::now(),
            phase: String::new(),
            progress_from: 0,
            phase_started: std::time::Instant::now(),
            thumbnails: Vec::new(),
            losses: Vec::new(),
            steps: 0,
            mode: if has_gt { Mode::KnownPoses } else { Mode::PoseFree },
            result: None,
            log: Vec::new(),
            playing: false,
            scene: None,
            preview_mesh: None,
            orbit: Orbit::default(),
            gpu_view: false,
            tab: Tab::Frame,
            zoom: 1.0,
            pan: egui::Vec2::ZERO,
            capture: None,
            capture_preview: None,
            webcams: None,
        };
        // Reopening a scan reopens its last result (the project lives in SCAN/studio/).
        if let Ok(scan) = &app.scan
            && let Some(outcome) = jobs::load_outcome(&scan.root.join(STUDIO_FOLDER).join("result"), scan.len())
        {
            let truth = scan.gt_poses().ok().flatten();
            app.scene = Some(Scene::new(&outcome.mesh, &outcome.poses, truth.as_deref()));
            app.log.push(format!("reopened the last result in {}", outcome.folder.display()));
            app.result = Some(outcome);
        }
        if let Ok(scan) = &app.scan
            && let Some(saved) = crate::settings::load(&scan.root.join(STUDIO_FOLDER))
        {
            app.mode = if saved.pose_free || !has_gt { Mode::PoseFree } else { Mode::KnownPoses };
            app.frame = saved.frame.min(scan.len().saturating_sub(1));
        }
        // Nothing is written until the user changes something.
        app.saved_settings = Some(app.settings());
        app.refresh_states();
        app
    }

    /// The settings to keep: the reconstruction mode and the frame.
    fn settings(&self) -> crate::settings::Settings {
        crate::settings::Settings { pose_free: self.mode == Mode::PoseFree, frame: self.frame }
    }

    /// Writes the settings when they changed: at once for the mode, at most once a second for the
    /// frame (playback changes it every pass). A failure is reported once, not once per pass.
    fn persist_settings(&mut self) {
        let Ok(scan) = &self.scan else { return };
        let now = self.settings();
        if self.saved_settings == Some(now) {
            return;
        }
        let mode_changed = self.saved_settings.is_none_or(|s| s.pose_free != now.pose_free);
        if !mode_changed && self.settings_saved_at.elapsed().as_secs_f64() < 1.0 {
            return;
        }
        if let Err(e) = crate::settings::save(&scan.root.join(STUDIO_FOLDER), &now) {
            self.log.push(format!("warning: the studio's settings are not saved: {e}"));
        }
        self.saved_settings = Some(now);
        self.settings_saved_at = std::time::Instant::now();
    }

    /// Replaces the open scan by the one at `path` (a running job is cancelled first).
    /// Draws the 3D view with wgpu when the app runs on it (eframe's default renderer).
    pub fn with_gpu_view(mut self, render_state: Option<&eframe::egui_wgpu::RenderState>) -> Self {
        if let Some(rs) = render_state {
            crate::view3d_gpu::install(rs);
            self.gpu_view = true;
        }
        self
    }

    pub fn open_scan(&mut self, path: PathBuf) {
        self.cancel();
        let log = std::mem::take(&mut self.log);
        *self = Self::open(path);
        self.log = log;
    }

    /// Writes new intrinsics into the open scan's camera.json (distortion kept), e.g. after an
    /// uncalibrated import, and reopens it.
    pub fn set_intrinsics(&mut self, k: fmov_core::camera::Intrinsics) {
        let Ok(scan) = &self.scan else { return };
        let camera = fmov_core::camera::Camera { intrinsics: k, ..scan.camera };
        match fmov_core::scan::write_camera(&scan.root.join("camera.json"), &camera) {
            Ok(()) => {
                self.log.push(format!("camera.json: fx {:.1} fy {:.1} cx {:.1} cy {:.1}", k.fx, k.fy, k.cx, k.cy));
                self.reload_scan();
            }
            Err(e) => self.log.push(format!("error: {e}")),
        }
    }

    fn camera_ui(&mut self, ui: &mut egui::Ui) {
        let Ok(scan) = &self.scan else { return };
        let mut k = scan.camera.intrinsics;
        let mut save = false;
        egui::CollapsingHeader::new("Intrinsics").show(ui, |ui| {
            egui::Grid::new("intrinsics").show(ui, |ui| {
                for (name, v) in [("fx", &mut k.fx), ("fy", &mut k.fy), ("cx", &mut k.cx), ("cy", &mut k.cy)] {
                    ui.label(name);
                    ui.add(egui::DragValue::new(v).speed(0.5).range(0.0..=1e5));
                    ui.end_row();
                }
            });
            save = ui.button("Save camera.json").on_hover_text("from a calibration, or a better guess").clicked();
        });
        if save {
            self.set_intrinsics(k);
        }
    }

    /// Starts previewing `source`; Record writes its frames into a new scan folder beside the open one.
    pub fn start_capture(&mut self, source: SourceFactory) {
        let parent =
            self.scan_path.parent().filter(|p| p.is_dir()).map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        self.capture = Some(Capture::start(source, move || {
            let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            (0..).map(|i| parent.join(format!("capture-{secs}-{i}"))).find(|p| !p.exists()).unwrap_or_default()
        }));
        self.tab = Tab::Capture;
    }

    /// Starts or stops recording the running capture.
    pub fn set_recording(&mut self, on: bool) {
        if let Some(c) = &self.capture {
            c.set_recording(on);
        }
    }

    pub fn capturing(&self) -> bool {
        self.capture.is_some()
    }

    fn poll_capture(&mut self, ctx: &egui::Context) {
        let Some(capture) = &mut self.capture else { return };
        let Some(events) = capture.poll() else {
            self.capture = None;
            return;
        };
        let mut open = None;
        for event in events {
            match event {
                CaptureEvent::Preview(frame) => {
                    let colour =
                        egui::ColorImage::from_rgb([frame.width() as usize, frame.height() as usize], frame.as_raw());
                    match &mut self.capture_preview {
                        Some(t) => t.set(colour, egui::TextureOptions::LINEAR),
                        None => {
                            self.capture_preview =
                                Some(ctx.load_texture("capture", colour, egui::TextureOptions::LINEAR))
                        }
                    }
                }
                CaptureEvent::Recorded { folder, frames } => {
                    self.log.push(format!(
                        "recorded {frames} frames into {}; warning: uncalibrated camera ({:.0}-degree field of view guessed)",
                        folder.display(),
                        crate::capture::WEBCAM_FOV_DEG
                    ));
                    open = Some(folder);
                }
                CaptureEvent::Failed(e) => self.log.push(format!("error: capture: {e}")),
            }
        }
        if let Some(folder) = open {
            self.capture = None;
            self.open_scan(folder);
        }
    }

    fn capture_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Capture");
        if ui.button("Find webcams").clicked() {
            self.webcams = Some(Webcam::list());
        }
        let mut start = None;
        match &self.webcams {
            Some(Ok(list)) if list.is_empty() => {
                ui.colored_label(
                    egui::Color32::LIGHT_RED,
                    "no camera found: connect one (and check the permissions of /dev/video*), or import a video",
                );
            }
            Some(Ok(list)) => {
                for (index, name) in list {
                    if ui.button(format!("Preview {name}")).clicked() {
                        start = Some(*index);
                    }
                }
            }
            Some(Err(e)) => {
                ui.colored_label(egui::Color32::LIGHT_RED, format!("the cameras cannot be listed: {e}"));
            }
            None => {}
        }
        if let Some(index) = start {
            self.start_capture(Box::new(move || {
                Webcam::open(index).map(|w| Box::new(w) as Box<dyn crate::capture::FrameSource>)
            }));
        }
        if let Some(recording) = self.capture.as_ref().map(Capture::recording) {
            let mut close = false;
            ui.horizontal(|ui| {
                if ui.button(if recording { "Stop recording" } else { "Record" }).clicked() {
                    self.set_recording(!recording);
                }
                close = ui.button("Close camera").clicked();
            });
            if close {
                self.set_recording(false);
                self.capture = None;
            }
        }
    }

    /// Imports `source` (image folder, video, transforms.json, COLMAP model) into a new scan folder
    /// beside it, in the background, then opens it.
    pub fn import(&mut self, source: PathBuf) {
        if self.job.is_some() {
            self.log.push("busy: wait for the running job or cancel it".into());
            return;
        }
        let stem = source.file_stem().map_or_else(|| "import".into(), |s| s.to_string_lossy().into_owned());
        let parent = source.parent().unwrap_or(Path::new("."));
        let out = (0..)
            .map(|i| parent.join(if i == 0 { format!("{stem}_scan") } else { format!("{stem}_scan{i}") }))
            .find(|p| !p.exists())
            .unwrap_or_else(|| parent.join(format!("{stem}_scan")));
        self.phase = format!("importing {}", source.display());
        self.job = Some(jobs::import(source, out));
    }

    /// How the next reconstruction runs.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn frame(&self) -> usize {
        self.frame
    }

    /// (done, total) of the running job's current phase (total 0: unknown).
    pub fn progress(&self) -> Option<(usize, usize)> {
        self.progress
    }

    pub fn busy(&self) -> bool {
        self.job.is_some()
    }

    pub fn result(&self) -> Option<&Outcome> {
        self.result.as_ref()
    }

    pub fn log(&self) -> &[String] {
        &self.log
    }

    /// Cameras drawn in the 3D view (0 before a reconstruction).
    pub fn cameras_in_view(&self) -> usize {
        self.scene.as_ref().map_or(0, Scene::cameras)
    }

    /// Steps for the next reconstruction (0: the fast preset's).
    pub fn set_steps(&mut self, steps: usize) {
        self.steps = steps;
    }

    fn refresh_states(&mut self) {
        let Ok(scan) = &self.scan else { return };
        let key: std::collections::HashSet<usize> = self.keyframes.keyframes.iter().map(|k| k.frame).collect();
        let poses = self.result.as_ref().map(|r| &r.poses);
        let diagnosis = self.result.as_ref().map(|r| &r.diagnosis);
        let listed =
            |list: fn(&jobs::Diagnosis) -> &Vec<usize>, i: usize| diagnosis.is_some_and(|d| list(d).contains(&i));
        self.states = scan
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| FrameState {
                mask: match (key.contains(&i), f.mask.is_some()) {
                    (true, _) => MaskState::Keyframe,
                    (false, true) => MaskState::Tracked,
                    (false, false) => MaskState::None,
                },
                pose: PoseState::of_result(
                    poses.and_then(|p| p.get(i)).is_some_and(Option::is_some),
                    listed(|d| &d.lost_frames, i),
                    listed(|d| &d.held_frames, i),
                ),
            })
            .collect();
    }

    /// Adds a click (image pixels) on the current frame and re-runs segmentation and tracking.
    pub fn click(&mut self, x: f32, y: f32, positive: bool) {
        let mut clicks = self.frame_clicks();
        clicks.push(Click { x, y, positive });
        self.run_masks(clicks);
    }

    /// Undoes the last mask run (a click on any frame, or `fmov masks`): the masks and keyframes from
    /// before it come back, and the undone ones are kept in the scan's `masks.undone-*` folder.
    pub fn undo_masks(&mut self) {
        self.step_mask_history(|root| match fmov_core::masks::history::undo_last_run(root) {
            Ok(u) => match u.restored {
                Some(_) => format!(
                    "undone: the {} masks from before the last click are back (the undone ones are in {})",
                    u.masks,
                    u.kept_in.display()
                ),
                None => {
                    format!("undone: the first click; no masks now (the undone ones are in {})", u.kept_in.display())
                }
            },
            Err(e) => format!("nothing undone: {e}"),
        });
    }

    /// Redoes the last undo (until the next click): its masks and keyframes come back, and the ones
    /// they replace become the newest backup, which the next undo puts back.
    pub fn redo_masks(&mut self) {
        self.step_mask_history(|root| match fmov_core::masks::history::redo_last_undo(root) {
            Ok(r) => format!("redone: the {} masks of the click undone last are back", r.masks),
            Err(e) => format!("nothing redone: {e}"),
        });
    }

    /// One step through the masks' history (undo or redo) on the open scan's folder, unless a job is
    /// running: logs the step's line and reloads the scan.
    fn step_mask_history(&mut self, step: impl FnOnce(&std::path::Path) -> String) {
        let Ok(scan) = &self.scan else { return };
        if self.job.is_some() {
            self.log.push("busy: wait for the running job or cancel it".into());
            return;
        }
        let line = step(&scan.root);
        self.log.push(line);
        self.reload_scan();
    }

    fn frame_clicks(&self) -> Vec<Click> {
        self.keyframes.keyframes.iter().find(|k| k.frame == self.frame).map(|k| k.clicks.clone()).unwrap_or_default()
    }

    fn run_masks(&mut self, clicks: Vec<Click>) {
        let Ok(scan) = &self.scan else { return };
        if self.job.is_some() {
            self.log.push("busy: wait for the running job or cancel it".into());
            return;
        }
        self.phase = format!("tracking masks from frame {}", self.frame);
        self.progress = None;
        self.job = Some(jobs::track_masks(scan.clone(), self.frame, clicks));
    }

    /// Starts a reconstruction in the background.
    pub fn start_reconstruction(&mut self) {
        let Ok(scan) = &self.scan else { return };
        if self.job.is_some() {
            return;
        }
        // Masks may have changed since the scan was opened.
        let scan = match Scan::open(&scan.root) {
            Ok(s) => s,
            Err(e) => {
                self.log.push(e.to_string());
                return;
            }
        };
        self.losses.clear();
        self.preview_mesh = None;
        self.phase = "starting".into();
        self.phase_started = std::time::Instant::now();
        let folder = scan.root.join(STUDIO_FOLDER).join("result");
        let request = ReconstructionRequest { mode: self.mode, steps: self.steps };
        self.job = Some(jobs::reconstruct(scan, request, folder));
    }

    pub fn cancel(&mut self) {
        if let Some(job) = &self.job {
            job.cancel();
        }
    }

    /// Applies what the running job reported; call once per frame (the UI does).
    pub fn poll(&mut self) {
        let Some(job) = &mut self.job else { return };
        let events = job.poll();
        let finished = job.finished();
        let mut open_after = None;
        for event in events {
            match event {
                Event::Progress { done, total } => {
                    if self.progress.is_none() {
                        self.progress_from = done.saturating_sub(1);
                        self.phase_started = std::time::Instant::now();
                    }
                    self.progress = Some((done, total));
                }
                Event::Phase(p) => {
                    self.phase = p;
                    self.progress = None;
                    self.phase_started = std::time::Instant::now();
                }
                Event::Step(s) => {
                    self.losses.push([self.losses.len() as f64, f64::from(s.loss)]);
                    if self.progress.is_none_or(|(_, total)| total == 0) {
                        self.progress = Some((s.step + 1, 0));
                    }
                }
                Event::Warning(w) => self.log.push(format!("warning: {w}")),
                Event::Frames(f) => {
                    self.progress = Some((f.added, f.total));
                    if let Some(mesh) = f.preview {
                        self.preview_mesh = Some(mesh);
                    }
                    let mesh = self.preview_mesh.clone().unwrap_or_default();
                    self.scene = Some(Scene::live(&mesh, &f.virtual_poses));
                    for (state, pose) in self.states.iter_mut().zip(&f.virtual_poses) {
                        state.pose = if pose.is_some() { PoseState::Virtual } else { PoseState::None };
                    }
                }
                Event::MasksDone(r) => {
                    self.log.push(r.unwrap_or_else(|e| format!("error: {e}")));
                    self.reload_scan();
                }
                Event::ReconstructionDone(r) => match r {
                    Ok(outcome) => {
                        self.log.push(format!(
                            "reconstructed in {:.1} s: {} triangles; wrote {}",
                            outcome.wall_s,
                            outcome.mesh.triangles.len(),
                            outcome.folder.display()
                        ));
                        let truth = self.scan.as_ref().ok().and_then(|s| s.gt_poses().ok().flatten());
                        self.scene = Some(Scene::new(&outcome.mesh, &outcome.poses, truth.as_deref()));
                        self.result = Some(*outcome);
                        self.refresh_states();
                        self.tab = Tab::View3d;
                    }
                    Err(e) => self.log.push(format!("error: {e}")),
                },
                Event::ImportDone(r) => match r {
                    Ok((scan, warnings)) => {
                        self.log.extend(warnings.into_iter().map(|w| format!("warning: {w}")));
                        self.log
                            .push(format!("imported into {}: click on the object to make its masks", scan.display()));
                        open_after = Some(scan);
                    }
                    Err(e) => self.log.push(format!("error: {e}")),
                },
            }
        }
        if finished {
            self.job = None;
            self.phase.clear();
            self.progress = None;
        }
        if let Some(scan) = open_after {
            self.open_scan(scan);
        }
    }

    fn reload_scan(&mut self) {
        if let Ok(scan) = Scan::open(&self.scan_path) {
            self.keyframes = Keyframes::read(&scan).unwrap_or_default();
            self.scan = Ok(scan);
        }
        self.masks_version += 1;
        self.refresh_states();
    }

    /// Writes the result's poses as nerfstudio's transforms.json (or a COLMAP model) into `dir`.
    pub fn export_poses(&mut self, colmap: bool, dir: &Path) {
        let (Ok(scan), Some(result)) = (&self.scan, &self.result) else {
            self.log.push("nothing to export yet: reconstruct first".into());
            return;
        };
        let line =
            jobs::export_poses(scan, result, colmap, dir).unwrap_or_else(|e| format!("error: export failed: {e}"));
        self.log.push(line);
    }

    /// Copies the result's textured mesh (GLB, or OBJ + MTL + PNG, by extension) to `path`.
    pub fn export_textured(&mut self, path: &Path) {
        let Some(result) = &self.result else { return };
        match TriMesh::load(&result.folder.join("mesh_textured.glb")).and_then(|m| m.save(path)) {
            Ok(()) => self.log.push(format!("exported {}", path.display())),
            Err(e) => self.log.push(format!("error: export failed: {e}")),
        }
    }

    /// Copies the result's mesh to `path` (GLB, PLY or OBJ by extension).
    pub fn export_mesh(&mut self, path: &Path) {
        let Some(result) = &self.result else {
            self.log.push("nothing to export yet: reconstruct first".into());
            return;
        };
        match result.mesh.save(path) {
            Ok(()) => self.log.push(format!("exported {}", path.display())),
            Err(e) => self.log.push(format!("error: export failed: {e}")),
        }
    }

    pub fn select_frame(&mut self, frame: usize) {
        if let Ok(scan) = &self.scan {
            self.frame = frame.min(scan.len().saturating_sub(1));
        }
    }

    /// The whole window.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        self.poll();
        self.persist_settings();
        if self.saved_settings != Some(self.settings()) {
            // A frame change waiting for its second: come back to write it even if nothing moves.
            ui.ctx().request_repaint_after(std::time::Duration::from_secs(1));
        }
        self.poll_capture(ui.ctx());
        if self.job.is_some() || self.playing || self.capture.is_some() {
            ui.ctx().request_repaint();
        }
        egui::Panel::top("top").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.heading("fmov studio");
                // The folder's name (the full path on hover): snapshots must not depend on where it lies.
                let name = self
                    .scan_path
                    .file_name()
                    .map_or_else(|| self.scan_path.display().to_string(), |n| n.to_string_lossy().into_owned());
                ui.label(name).on_hover_text(self.scan_path.display().to_string());
                ui.separator();
                if ui.button("Open scan…").clicked()
                    && let Some(folder) = rfd::FileDialog::new().set_title("Open a scan folder").pick_folder()
                {
                    self.open_scan(folder);
                }
                if ui
                    .button("Import images…")
                    .on_hover_text("an image folder, a transforms.json dataset or a COLMAP model")
                    .clicked()
                    && let Some(folder) = rfd::FileDialog::new().set_title("Import a folder of images").pick_folder()
                {
                    self.import(folder);
                }
                if ui.button("Import video…").clicked()
                    && let Some(file) = rfd::FileDialog::new()
                        .set_title("Import a video")
                        .add_filter("video", &["mp4", "mov", "mkv", "avi", "webm", "m4v"])
                        .pick_file()
                {
                    self.import(file);
                }
            });
        });
        egui::Panel::bottom("log").show(ui, |ui| {
            for line in self.log.iter().rev().take(3).rev() {
                let colour =
                    if line.starts_with("error") { egui::Color32::LIGHT_RED } else { ui.visuals().text_color() };
                ui.colored_label(colour, line);
            }
        });
        if self.scan.is_ok() {
            egui::Panel::bottom("timeline").show(ui, |ui| self.timeline_ui(ui));
            egui::Panel::left("side").min_size(260.0).show(ui, |ui| self.side_ui(ui));
        }
        egui::CentralPanel::default().show(ui, |ui| match &self.scan {
            Ok(_) => {
                ui.horizontal(|ui| {
                    ui.selectable_value(&mut self.tab, Tab::Frame, "Frame");
                    ui.add_enabled_ui(self.scene.is_some(), |ui| ui.selectable_value(&mut self.tab, Tab::View3d, "3D"));
                    ui.add_enabled_ui(self.capture.is_some(), |ui| ui.selectable_value(&mut self.tab, Tab::Capture, "Camera"));
                    if self.tab == Tab::Frame && self.zoom > 1.0 && ui.button("Fit").clicked() {
                        self.zoom = 1.0;
                    }
                    if self.tab == Tab::Frame {
                        ui.weak("left click: object · right click: not object · Ctrl+Z: undo · Ctrl+Shift+Z: redo · scroll: zoom · middle drag: pan");
                    }
                });
                match (&self.tab, &self.scene, &self.capture_preview) {
                    (Tab::View3d, Some(scene), _) => crate::view3d::show(ui, scene, &mut self.orbit, self.frame, self.gpu_view),
                    (Tab::Capture, _, Some(preview)) if self.capture.is_some() => {
                        let size = preview.size_vec2();
                        let scale = (ui.available_width() / size.x).min(ui.available_height() / size.y);
                        ui.add(egui::Image::new((preview.id(), size * scale)));
                    }
                    _ => self.frame_ui(ui),
                }
            }
            Err(message) => {
                ui.heading("This folder cannot be opened as a scan");
                ui.colored_label(egui::Color32::LIGHT_RED, message.clone());
            }
        });
    }

    fn side_ui(&mut self, ui: &mut egui::Ui) {
        let Ok(scan) = &self.scan else { return };
        let k = scan.camera.intrinsics;
        ui.heading("Scan");
        ui.label(format!("{} frames, {} x {} px", scan.len(), k.width, k.height));
        ui.label(format!("masks: {} of {}", scan.mask_count(), scan.len()));
        ui.label(format!("ground truth: {}", if scan.gt_poses_path().is_some() { "yes" } else { "no" }));
        let has_gt = scan.gt_poses_path().is_some();
        self.camera_ui(ui);
        ui.separator();
        self.capture_ui(ui);
        ui.separator();
        ui.heading("Reconstruction");
        ui.horizontal(|ui| {
            ui.radio_value(&mut self.mode, Mode::PoseFree, "pose-free");
            ui.add_enabled_ui(has_gt, |ui| ui.radio_value(&mut self.mode, Mode::KnownPoses, "known poses"));
        });
        ui.horizontal(|ui| {
            let idle = self.job.is_none();
            if ui.add_enabled(idle, egui::Button::new("Reconstruct")).clicked() {
                self.start_reconstruction();
            }
            let paused = self.job.as_ref().is_some_and(Job::paused);
            let reconstructing = self.job.as_ref().is_some_and(|j| j.label == "reconstruction");
            if ui.add_enabled(reconstructing, egui::Button::new(if paused { "Resume" } else { "Pause" })).clicked()
                && let Some(job) = &self.job
            {
                job.set_paused(!paused);
            }
            if ui.add_enabled(!idle, egui::Button::new("Cancel")).clicked() {
                self.cancel();
            }
        });
        if let Some(job) = &self.job {
            let state = if job.paused() { " (paused)" } else { "" };
            ui.label(format!("{}: {}{state}", job.label, self.phase));
            let elapsed = self.phase_started.elapsed().as_secs_f64();
            match self.progress {
                Some((done, total)) if total > 0 => {
                    ui.add(egui::ProgressBar::new(done as f32 / total as f32).text(format!("{done} / {total}")));
                    let timed = done.saturating_sub(self.progress_from).max(1);
                    let eta = elapsed / timed as f64 * total.saturating_sub(done) as f64;
                    ui.label(format!("{elapsed:.0} s, about {eta:.0} s left"));
                }
                Some((step, _)) => {
                    ui.label(format!("step {step}, {elapsed:.0} s"));
                }
                None => {}
            }
        }
        if !self.losses.is_empty() {
            let points = egui_plot::PlotPoints::from(self.losses.clone());
            egui_plot::Plot::new("loss")
                .height(140.0)
                .allow_scroll(false)
                .show(ui, |plot| plot.line(egui_plot::Line::new("loss", points)));
        }
        let info = self.result.as_ref().map(|r| {
            (
                r.mesh.triangles.len(),
                r.poses.iter().flatten().count(),
                r.diagnosis.lost_frames.len(),
                r.diagnosis.blurred_surface,
                r.metrics.clone(),
                r.folder.clone(),
            )
        });
        if let Some((triangles, posed, lost, blurred, metrics, folder)) = info {
            ui.separator();
            ui.heading("Result");
            ui.label(format!("{} triangles, {} poses", triangles, posed));
            let warn = ui.visuals().warn_fg_color;
            if lost > 0 {
                ui.colored_label(warn, format!("{lost} frames lost track (marked on the timeline)"));
            }
            if blurred {
                ui.colored_label(warn, "The surface stayed blurred: the poses are likely off");
            }
            if let Some(m) = &metrics {
                egui::Grid::new("metrics").show(ui, |ui| {
                    let row = |ui: &mut egui::Ui, name: &str, v: Option<f64>, unit: &str| {
                        ui.label(name);
                        ui.label(v.map_or("-".to_string(), |v| format!("{v:.2} {unit}")));
                        ui.end_row();
                    };
                    row(ui, "AUC_ATE", Some(m.auc_ate), "");
                    row(ui, "RPE_t", m.rpe_t_cm, "cm");
                    row(ui, "RPE_r", m.rpe_r_deg, "deg");
                    row(ui, "HD_RMSE", m.hd_rmse_mm, "mm");
                });
            }
            let target = folder.join("export.glb");
            ui.horizontal(|ui| {
                if ui.button("Export GLB").on_hover_text(target.display().to_string()).clicked() {
                    self.export_mesh(&target);
                }
                if ui.button("Export as…").clicked()
                    && let Some(path) = rfd::FileDialog::new()
                        .set_title("Export the mesh")
                        .set_file_name("mesh.glb")
                        .add_filter("mesh", &["glb", "ply", "obj"])
                        .save_file()
                {
                    self.export_mesh(&path);
                }
            });
            ui.horizontal(|ui| {
                let textured = folder.join("mesh_textured.glb").is_file();
                if ui
                    .add_enabled(textured, egui::Button::new("Textured…"))
                    .on_hover_text("GLB, or OBJ + MTL + PNG")
                    .clicked()
                    && let Some(path) = rfd::FileDialog::new()
                        .set_title("Export the textured mesh")
                        .set_file_name("mesh_textured.glb")
                        .add_filter("mesh", &["glb", "obj"])
                        .save_file()
                {
                    self.export_textured(&path);
                }
                for (label, colmap) in [("nerfstudio…", false), ("COLMAP…", true)] {
                    if ui.button(label).on_hover_text("poses for other tools, into a folder").clicked()
                        && let Some(dir) =
                            rfd::FileDialog::new().set_title("Export the poses into a folder").pick_folder()
                    {
                        self.export_poses(colmap, &dir);
                    }
                }
            });
        }
    }

    fn timeline_ui(&mut self, ui: &mut egui::Ui) {
        let n = self.states.len();
        ui.horizontal(|ui| {
            if ui.button(if self.playing { "Pause" } else { "Play" }).clicked() {
                self.playing = !self.playing;
            }
            let mut frame = self.frame;
            ui.add(egui::Slider::new(&mut frame, 0..=n.saturating_sub(1)).text("frame"));
            if self.playing {
                frame = (frame + 1) % n.max(1);
            }
            self.select_frame(frame);
        });
        self.load_thumbnails(ui.ctx());
        if let Some(i) = crate::timeline::thumbnails(ui, &self.thumbnails) {
            let frames = crate::timeline::thumbnail_frames(self.states.len());
            self.select_frame(frames[i]);
        }
        if let Some(frame) = crate::timeline::strip(ui, &self.states, self.frame) {
            self.select_frame(frame);
        }
    }

    fn frame_ui(&mut self, ui: &mut egui::Ui) {
        self.load_textures(ui.ctx());
        let Some(tex) = &self.textures else { return };
        let size = tex.image.size_vec2();
        // The frame fits the area at zoom 1; scrolling zooms about the cursor, a middle drag pans.
        let (area, response) = ui.allocate_exact_size(ui.available_size(), egui::Sense::click_and_drag());
        let fit = (area.width() / size.x).min(area.height() / size.y);
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0
                && let Some(cursor) = response.hover_pos()
            {
                let old = fit * self.zoom;
                let origin = area.center() - size * old / 2.0 + self.pan;
                let under = (cursor - origin) / old;
                self.zoom = (self.zoom * (scroll * 0.003).exp()).clamp(1.0, 16.0);
                let new = fit * self.zoom;
                self.pan = cursor - under * new - (area.center() - size * new / 2.0);
            }
        }
        if response.dragged_by(egui::PointerButton::Middle) {
            self.pan += response.drag_delta();
        }
        if self.zoom <= 1.0 {
            self.pan = egui::Vec2::ZERO;
        }
        let scale = fit * self.zoom;
        let rect = egui::Rect::from_min_size(area.center() - size * scale / 2.0 + self.pan, size * scale);
        let painter = ui.painter_at(area);
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        painter.image(tex.image.id(), rect, uv, egui::Color32::WHITE);
        if let Some(mask) = &tex.mask {
            painter.image(mask.id(), rect, uv, egui::Color32::WHITE);
        }
        for c in self.frame_clicks() {
            let p = rect.min + egui::vec2(c.x, c.y) * scale;
            let colour = if c.positive { egui::Color32::GREEN } else { egui::Color32::RED };
            painter.circle_filled(p, 5.0, colour);
        }
        response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Button, true, "frame view"));
        if let Some(pos) = response.interact_pointer_pos().filter(|p| rect.contains(*p)) {
            let p = (pos - rect.min) / scale;
            if response.clicked() {
                self.click(p.x, p.y, true);
            } else if response.secondary_clicked() {
                self.click(p.x, p.y, false);
            }
        }
        let (undo, redo) = ui.input(|i| {
            let z = i.modifiers.command && i.key_pressed(egui::Key::Z);
            (z && !i.modifiers.shift, (z && i.modifiers.shift) || (i.modifiers.command && i.key_pressed(egui::Key::Y)))
        });
        if undo {
            self.undo_masks();
        } else if redo {
            self.redo_masks();
        }
    }

    /// Loads a few missing timeline thumbnails per pass, so that opening a long scan never stalls the UI.
    fn load_thumbnails(&mut self, ctx: &egui::Context) {
        let Ok(scan) = &self.scan else { return };
        let wanted = crate::timeline::thumbnail_frames(scan.len());
        if self.thumbnails.len() != wanted.len() {
            self.thumbnails = vec![None; wanted.len()];
        }
        let missing: Vec<usize> = (0..wanted.len()).filter(|&i| self.thumbnails[i].is_none()).take(2).collect();
        for i in missing {
            let Ok(image) = scan.load_frame(wanted[i]) else { continue };
            let small = image::imageops::thumbnail(&image, 96, 96 * image.height() / image.width().max(1));
            let colour = egui::ColorImage::from_rgb([small.width() as usize, small.height() as usize], small.as_raw());
            self.thumbnails[i] =
                Some(ctx.load_texture(format!("thumb {}", wanted[i]), colour, egui::TextureOptions::LINEAR));
            ctx.request_repaint();
        }
    }

    fn load_textures(&mut self, ctx: &egui::Context) {
        let Ok(scan) = &self.scan else { return };
        if self.textures.as_ref().is_some_and(|t| t.frame == self.frame && t.masks_version == self.masks_version) {
            return;
        }
        let image = match scan.load_frame(self.frame) {
            Ok(i) => i,
            Err(e) => {
                self.log.push(format!("error: {e}"));
                self.textures = None;
                return;
            }
        };
        let size = [image.width() as usize, image.height() as usize];
        let colour = egui::ColorImage::from_rgb(size, image.as_raw());
        let image = ctx.load_texture(format!("frame {}", self.frame), colour, egui::TextureOptions::LINEAR);
        // The mask as a translucent blue overlay.
        let mask = scan.load_mask(self.frame).ok().flatten().map(|m| {
            let pixels: Vec<egui::Color32> = m
                .pixels()
                .map(|p| {
                    if p.0[0] > 127 {
                        egui::Color32::from_rgba_unmultiplied(40, 120, 255, 110)
                    } else {
                        egui::Color32::TRANSPARENT
                    }
                })
                .collect();
            let overlay = egui::ColorImage {
                size: [m.width() as usize, m.height() as usize],
                pixels,
                source_size: egui::vec2(m.width() as f32, m.height() as f32),
            };
            ctx.load_texture(format!("mask {}", self.frame), overlay, egui::TextureOptions::NEAREST)
        });
        self.textures = Some(FrameTextures { frame: self.frame, masks_version: self.masks_version, image, mask });
    }
}

impl eframe::App for StudioApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        StudioApp::ui(self, ui);
    }
}
