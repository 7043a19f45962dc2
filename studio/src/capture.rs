//! Live capture: frames from a webcam (nokhwa) or any other `FrameSource`, previewed and, while
//! recording, written into a new scan folder. The camera is opened and read on its own thread.

use fmov_core::camera::{Camera, Intrinsics};
use fmov_core::scan::ScanWriter;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};

/// The field of view assumed for an uncalibrated webcam (horizontal, degrees).
pub const WEBCAM_FOV_DEG: f64 = 60.0;

/// Something that delivers RGB frames of one size.
pub trait FrameSource {
    fn frame(&mut self) -> Result<image::RgbImage, String>;
}

/// Opens a source on the capture thread (cameras need not be `Send`).
pub type SourceFactory = Box<dyn FnOnce() -> Result<Box<dyn FrameSource>, String> + Send>;

/// A webcam through nokhwa.
pub struct Webcam(nokhwa::Camera);

impl std::fmt::Debug for Webcam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Webcam")
    }
}

impl Webcam {
    /// The cameras the system offers: (index, name).
    pub fn list() -> Result<Vec<(u32, String)>, String> {
        let cameras = nokhwa::query(nokhwa::utils::ApiBackend::Auto).map_err(|e| e.to_string())?;
        Ok(cameras
            .iter()
            .enumerate()
            .map(|(i, c)| (c.index().as_index().unwrap_or(i as u32), c.human_name()))
            .collect())
    }

    pub fn open(index: u32) -> Result<Self, String> {
        use nokhwa::pixel_format::RgbFormat;
        use nokhwa::utils::{CameraIndex, RequestedFormat, RequestedFormatType};
        let format = RequestedFormat::new::<RgbFormat>(RequestedFormatType::AbsoluteHighestFrameRate);
        let mut camera = nokhwa::Camera::new(CameraIndex::Index(index), format)
            .map_err(|e| format!("camera {index} cannot be opened: {e}"))?;
        camera.open_stream().map_err(|e| format!("camera {index} does not stream: {e}"))?;
        Ok(Self(camera))
    }
}

impl FrameSource for Webcam {
    fn frame(&mut self) -> Result<image::RgbImage, String> {
        let buffer = self.0.frame().map_err(|e| format!("the camera stopped: {e}"))?;
        let image = buffer.decode_image::<nokhwa::pixel_format::RgbFormat>().map_err(|e| e.to_string())?;
        image::RgbImage::from_raw(image.width(), image.height(), image.into_raw())
            .ok_or_else(|| "the camera delivered a frame of the wrong size".to_string())
    }
}

/// Frames from memory, in a loop (tests, demos).
#[derive(Debug)]
pub struct FrameList {
    pub frames: Vec<image::RgbImage>,
    next: usize,
}

impl FrameList {
    pub fn new(frames: Vec<image::RgbImage>) -> Self {
        Self { frames, next: 0 }
    }
}

impl FrameSource for FrameList {
    fn frame(&mut self) -> Result<image::RgbImage, String> {
        if self.frames.is_empty() {
            return Err("no frames".into());
        }
        let frame = self.frames[self.next % self.frames.len()].clone();
        self.next += 1;
        std::thread::sleep(std::time::Duration::from_millis(10));
        Ok(frame)
    }
}

/// What the capture thread reports.
#[derive(Debug)]
pub enum CaptureEvent {
    Preview(image::RgbImage),
    /// Recording stopped: the scan folder and the frames in it.
    Recorded {
        folder: PathBuf,
        frames: usize,
    },
    Failed(String),
}

/// A running capture.
#[derive(Debug)]
pub struct Capture {
    events: Receiver<CaptureEvent>,
    recording: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    pub recorded_frames: usize,
}

impl Capture {
    /// Opens the source on a new thread and previews it; recordings go to new folders made by `folder`.
    pub fn start(source: SourceFactory, folder: impl Fn() -> PathBuf + Send + 'static) -> Self {
        // A small buffer: a slow UI gets the newest frames, the camera never waits for it.
        let (tx, events) = sync_channel(4);
        let recording = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let (rec, halt) = (recording.clone(), stop.clone());
        std::thread::spawn(move || run(source, &folder, &tx, &rec, &halt));
        Self { events, recording, stop, recorded_frames: 0 }
    }

    pub fn set_recording(&self, on: bool) {
        self.recording.store(on, Ordering::Relaxed);
    }

    pub fn recording(&self) -> bool {
        self.recording.load(Ordering::Relaxed)
    }

    /// Events since the last call; `None` once the thread has ended.
    pub fn poll(&mut self) -> Option<Vec<CaptureEvent>> {
        let mut out = Vec::new();
        loop {
            match self.events.try_recv() {
                Ok(e) => out.push(e),
                Err(TryRecvError::Empty) => return Some(out),
                Err(TryRecvError::Disconnected) => return if out.is_empty() { None } else { Some(out) },
            }
        }
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

fn run(
    source: SourceFactory,
    folder: &dyn Fn() -> PathBuf,
    tx: &SyncSender<CaptureEvent>,
    recording: &AtomicBool,
    stop: &AtomicBool,
) {
    let mut source = match source() {
        Ok(s) => s,
        Err(e) => {
            let _ = tx.send(CaptureEvent::Failed(e));
            return;
        }
    };
    let mut writer: Option<(ScanWriter, usize)> = None;
    while !stop.load(Ordering::Relaxed) {
        let frame = match source.frame() {
            Ok(f) => f,
            Err(e) => {
                let _ = tx.send(CaptureEvent::Failed(e));
                break;
            }
        };
        if recording.load(Ordering::Relaxed) {
            if writer.is_none() {
                let camera = uncalibrated(frame.width(), frame.height());
                match ScanWriter::create(&folder(), &camera, false) {
                    Ok(w) => writer = Some((w, 0)),
                    Err(e) => {
                        let _ = tx.send(CaptureEvent::Failed(e.to_string()));
                        recording.store(false, Ordering::Relaxed);
                    }
                }
            }
            if let Some((w, count)) = &mut writer {
                if let Err(e) = w.write_frame(*count, &frame) {
                    let _ = tx.send(CaptureEvent::Failed(e.to_string()));
                    recording.store(false, Ordering::Relaxed);
                } else {
                    *count += 1;
                }
            }
        } else if let Some((w, frames)) = writer.take() {
            let _ = tx.send(CaptureEvent::Recorded { folder: w.root().to_path_buf(), frames });
        }
        let _ = tx.try_send(CaptureEvent::Preview(frame));
    }
    if let Some((w, frames)) = writer.take() {
        let _ = tx.send(CaptureEvent::Recorded { folder: w.root().to_path_buf(), frames });
    }
}

/// A webcam's camera without calibration: a 60-degree horizontal field of view, centred.
pub fn uncalibrated(width: u32, height: u32) -> Camera {
    Camera::pinhole(Intrinsics::from_horizontal_fov(width, height, WEBCAM_FOV_DEG))
}
