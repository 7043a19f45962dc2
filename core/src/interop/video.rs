//! Video files in: frames decoded by the `ffmpeg` program (Debian package `ffmpeg`) into lossless PNGs,
//! then imported like an image folder.

use super::images::{CameraSource, FrameSelection, import_images, list_images};
use super::nerfstudio::ImportSummary;
use super::{InteropError, io_error};
use std::path::Path;
use std::process::Command;

/// Makes a scan at `out` from the video at `path`: every `selection.every`-th frame, at most
/// `selection.max_frames`, at the video's own resolution and full colour precision.
pub fn import_video(
    path: &Path,
    out: &Path,
    source: &CameraSource,
    selection: FrameSelection,
    overwrite: bool,
) -> Result<ImportSummary, InteropError> {
    if !path.is_file() {
        return Err(InteropError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such video file"),
        });
    }
    let work =
        tempfile::Builder::new().prefix("fmov-video-").tempdir().map_err(io_error(Path::new("a temporary folder")))?;
    let every = selection.every.max(1);
    let mut command = Command::new("ffmpeg");
    command.args(["-hide_banner", "-loglevel", "error", "-nostdin", "-i"]).arg(path);
    // Frame-accurate selection by decode index, no duplicated or dropped frames (-fps_mode passthrough).
    command.args(["-vf", &format!("select=not(mod(n\\,{every}))"), "-fps_mode", "passthrough"]);
    if let Some(n) = selection.max_frames {
        command.args(["-frames:v", &n.to_string()]);
    }
    command.args(["-pix_fmt", "rgb24", "-start_number", "0"]).arg(work.path().join("%06d.png"));
    let output = match command.output() {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(InteropError::FfmpegMissing),
        Err(e) => return Err(InteropError::Ffmpeg { path: path.to_path_buf(), reason: e.to_string() }),
    };
    let stderr = String::from_utf8_lossy(&output.stderr);
    let tail: Vec<&str> = stderr.lines().rev().take(3).collect();
    if !output.status.success() {
        let reason = tail.into_iter().rev().collect::<Vec<_>>().join("; ");
        return Err(InteropError::Ffmpeg { path: path.to_path_buf(), reason });
    }
    let images = list_images(work.path())
        .map_err(|_| InteropError::Ffmpeg { path: path.to_path_buf(), reason: "it decoded no video frames".into() })?;
    import_images(&images, out, source, overwrite)
}
