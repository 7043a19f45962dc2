//! Frames in and out: an image folder becomes a scan (focal length from EXIF when present), and a
//! scan's posed frames and masks are copied out for other tools.

use super::nerfstudio::ImportSummary;
use super::{InteropError, io_error, link_or_copy};
use crate::camera::{Camera, Intrinsics};
use crate::scan::{Scan, ScanWriter};
use nalgebra::Isometry3;
use std::path::{Path, PathBuf};

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// A frame copied out: paths relative to the export folder.
#[derive(Debug, Clone)]
pub struct CopiedFrame {
    pub frame: usize,
    pub image: String,
    pub mask: Option<String>,
    pub pose: Isometry3<f64>,
}

/// Copies (hard-links where possible) the frames that have a pose to `dir/images/` and their masks to
/// `dir/masks/` (as `STEM.png`).
pub fn copy_frames_and_masks(
    scan: &Scan,
    poses: &[Option<Isometry3<f64>>],
    dir: &Path,
) -> Result<Vec<CopiedFrame>, InteropError> {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).map_err(io_error(&images))?;
    let mut out = Vec::new();
    for (frame, entry) in scan.frames.iter().enumerate() {
        let Some(pose) = poses.get(frame).copied().flatten() else { continue };
        let name = file_name(&entry.image);
        link_or_copy(&entry.image, &images.join(&name))?;
        let mask = match &entry.mask {
            Some(mask) => {
                let masks = dir.join("masks");
                std::fs::create_dir_all(&masks).map_err(io_error(&masks))?;
                let mask_name = file_name(mask);
                link_or_copy(mask, &masks.join(&mask_name))?;
                Some(format!("masks/{mask_name}"))
            }
            None => None,
        };
        out.push(CopiedFrame { frame, image: format!("images/{name}"), mask, pose });
    }
    Ok(out)
}

fn file_name(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Writes `images` as the scan's frames (PNG, in order) and `masks` (binarised at 127) where given;
/// every image must have the camera's size. Returns (frames, masks) written.
pub fn import_frames(
    writer: &ScanWriter,
    images: &[PathBuf],
    masks: &[Option<PathBuf>],
) -> Result<(usize, usize), InteropError> {
    let camera = crate::scan::read_camera(&writer.root().join("camera.json"))?;
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let mut mask_count = 0;
    for (i, path) in images.iter().enumerate() {
        let image = load(path)?.to_rgb8();
        check_size(path, image.dimensions(), (w, h))?;
        writer.write_frame(i, &image)?;
        if let Some(Some(mask_path)) = masks.get(i) {
            let mut mask = load(mask_path)?.to_luma8();
            check_size(mask_path, mask.dimensions(), (w, h))?;
            for p in mask.pixels_mut() {
                p.0[0] = if p.0[0] > 127 { 255 } else { 0 };
            }
            writer.write_mask(i, &mask)?;
            mask_count += 1;
        }
    }
    Ok((images.len(), mask_count))
}

fn load(path: &Path) -> Result<image::DynamicImage, InteropError> {
    image::open(path)
        .map_err(|e| InteropError::Parse { path: path.to_path_buf(), reason: format!("cannot read the image: {e}") })
}

fn check_size(path: &Path, found: (u32, u32), expected: (u32, u32)) -> Result<(), InteropError> {
    if found == expected {
        return Ok(());
    }
    Err(InteropError::WrongSize {
        path: path.to_path_buf(),
        expected_w: expected.0,
        expected_h: expected.1,
        found_w: found.0,
        found_h: found.1,
    })
}

/// Which frames of a folder or video to keep.
#[derive(Debug, Clone, Copy)]
pub struct FrameSelection {
    /// Keep every N-th frame (1: all).
    pub every: usize,
    pub max_frames: Option<usize>,
}

impl Default for FrameSelection {
    fn default() -> Self {
        Self { every: 1, max_frames: None }
    }
}

impl FrameSelection {
    pub fn apply<T: Clone>(&self, items: &[T]) -> Vec<T> {
        let kept = items.iter().step_by(self.every.max(1)).cloned();
        match self.max_frames {
            Some(n) => kept.take(n).collect(),
            None => kept.collect(),
        }
    }
}

/// How an image folder or a video gets its intrinsics.
#[derive(Debug, Clone, Default)]
pub struct CameraSource {
    /// A known camera (e.g. another scan's `camera.json`); its size must match the images.
    pub camera: Option<Camera>,
    /// The horizontal field of view in degrees, used when the images carry no EXIF focal length.
    pub fov_deg: Option<f64>,
}

/// The images of a folder, sorted by file name (time order).
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, InteropError> {
    let mut images: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io_error(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    images.sort();
    if images.is_empty() {
        return Err(InteropError::NoImages { path: dir.to_path_buf() });
    }
    Ok(images)
}

/// Makes a scan at `out` from the images of `dir` (no masks, no poses: run `fmov masks` next).
pub fn import_image_folder(
    dir: &Path,
    out: &Path,
    source: &CameraSource,
    selection: FrameSelection,
    overwrite: bool,
) -> Result<ImportSummary, InteropError> {
    let images = selection.apply(&list_images(dir)?);
    import_images(&images, out, source, overwrite)
}

/// Makes a scan at `out` from `images` (in order), with intrinsics from `source` or the EXIF data.
pub(crate) fn import_images(
    images: &[PathBuf],
    out: &Path,
    source: &CameraSource,
    overwrite: bool,
) -> Result<ImportSummary, InteropError> {
    let first = &images[0];
    let (w, h) = image::image_dimensions(first)
        .map_err(|e| InteropError::Parse { path: first.clone(), reason: format!("cannot read the image: {e}") })?;
    let mut summary = ImportSummary::default();
    let camera = match (&source.camera, exif_focal_px(first, w, h), source.fov_deg) {
        (Some(camera), _, _) => {
            check_size(first, (w, h), (camera.intrinsics.width, camera.intrinsics.height))?;
            *camera
        }
        (None, Some(f), _) => Camera::pinhole(Intrinsics::centred(w, h, f)),
        (None, None, Some(fov)) => {
            if !(fov > 1.0 && fov < 179.0) {
                return Err(InteropError::Parse {
                    path: first.clone(),
                    reason: format!("--fov {fov} is not a field of view in degrees (1 to 179)"),
                });
            }
            let k = Intrinsics::from_horizontal_fov(w, h, fov);
            summary.warnings.push(format!(
                "uncalibrated camera: focal length {:.1} px from --fov {fov} degrees (no EXIF data); poses and shape are only as good as that guess",
                k.fx
            ));
            Camera::pinhole(k)
        }
        (None, None, None) => return Err(InteropError::NoFocalLength { path: first.clone() }),
    };
    let writer = ScanWriter::create(out, &camera, overwrite)?;
    (summary.frames, summary.masks) = import_frames(&writer, images, &[])?;
    Ok(summary)
}

/// The focal length in pixels from EXIF: the 35 mm equivalent (36 mm across the longer side), else
/// the focal length and the focal-plane resolution.
fn exif_focal_px(path: &Path, width: u32, height: u32) -> Option<f64> {
    let file = std::fs::File::open(path).ok()?;
    let exif = exif::Reader::new().read_from_container(&mut std::io::BufReader::new(file)).ok()?;
    let long_side = f64::from(width.max(height));
    let number = |tag| {
        let field = exif.get_field(tag, exif::In::PRIMARY)?;
        match &field.value {
            exif::Value::Rational(v) => v.first().map(exif::Rational::to_f64),
            exif::Value::SRational(v) => v.first().map(exif::SRational::to_f64),
            exif::Value::Double(v) => v.first().copied(),
            exif::Value::Float(v) => v.first().map(|&x| f64::from(x)),
            exif::Value::Short(v) => v.first().map(|&x| f64::from(x)),
            exif::Value::Long(v) => v.first().map(|&x| f64::from(x)),
            _ => None,
        }
    };
    if let Some(f35) = number(exif::Tag::FocalLengthIn35mmFilm).filter(|&f| f > 0.0) {
        return Some(f35 / 36.0 * long_side);
    }
    let focal_mm = number(exif::Tag::FocalLength).filter(|&f| f > 0.0)?;
    let per_unit = number(exif::Tag::FocalPlaneXResolution).filter(|&r| r > 0.0)?;
    // Resolution unit: 2 = inch, 3 = centimetre (EXIF's default is inches).
    let unit_mm = match number(exif::Tag::FocalPlaneResolutionUnit) {
        Some(3.0) => 10.0,
        _ => 25.4,
    };
    Some(focal_mm * per_unit / unit_mm)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_selection_keeps_every_nth_up_to_a_maximum() {
        let items: Vec<usize> = (0..10).collect();
        assert_eq!(FrameSelection { every: 3, max_frames: None }.apply(&items), vec![0, 3, 6, 9]);
        assert_eq!(FrameSelection { every: 2, max_frames: Some(2) }.apply(&items), vec![0, 2]);
        assert_eq!(FrameSelection { every: 0, max_frames: None }.apply(&items).len(), 10);
    }

    /// `assets/fixtures/exif/` (made by the script beside them): a 35 mm-equivalent focal length, and
    /// a focal length with the focal-plane resolution.
    #[test]
    fn the_focal_length_comes_from_exif() {
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/fixtures/exif");
        for (name, fx) in [("phone.jpg", 28.0 / 36.0 * 64.0), ("sensor.jpg", 40.0)] {
            let dir = tempfile::tempdir().expect("tempdir");
            let images = dir.path().join("images");
            std::fs::create_dir_all(&images).expect("mkdir");
            std::fs::copy(fixtures.join(name), images.join(name)).expect("copy");
            let out = dir.path().join("scan");
            let summary =
                import_image_folder(&images, &out, &CameraSource::default(), FrameSelection::default(), false)
                    .expect("import");
            assert!(summary.warnings.is_empty(), "{:?}", summary.warnings);
            let k = Scan::open(&out).expect("scan").camera.intrinsics;
            assert!((k.fx - fx).abs() < 1e-9 && (k.fy - fx).abs() < 1e-9, "{name}: fx {} vs {fx}", k.fx);
            assert!((k.cx - 31.5).abs() < 1e-12 && (k.cy - 23.5).abs() < 1e-12);
        }
    }

    #[test]
    fn an_image_without_exif_needs_a_field_of_view() {
        let dir = tempfile::tempdir().expect("tempdir");
        let images = dir.path().join("images");
        std::fs::create_dir_all(&images).expect("mkdir");
        image::RgbImage::new(64, 48).save(images.join("a.png")).expect("png");
        let out = dir.path().join("scan");
        let err = import_image_folder(&images, &out, &CameraSource::default(), FrameSelection::default(), false)
            .expect_err("no focal length");
        assert!(matches!(err, InteropError::NoFocalLength { .. }), "{err}");
        assert!(err.to_string().contains("--fov"), "{err}");
        let source = CameraSource { camera: None, fov_deg: Some(90.0) };
        let summary = import_image_folder(&images, &out, &source, FrameSelection::default(), false).expect("import");
        assert_eq!(summary.frames, 1);
        assert!(summary.warnings[0].contains("uncalibrated"));
        let scan = Scan::open(&out).expect("scan");
        assert!((scan.camera.intrinsics.fx - 32.0).abs() < 1e-9, "90 degrees across 64 px: f = 32");
    }
}
