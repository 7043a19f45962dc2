//! Deep validation of a scan: decodes every frame and mask, checks sizes, ground truth, and summarises.

use super::{Scan, ScanError};
use crate::mesh::TriMesh;
use rayon::prelude::*;
use serde::Serialize;

/// Per-frame facts found by [`Scan::validate`].
#[derive(Debug, Clone, Serialize)]
pub struct FrameReport {
    pub stem: String,
    /// Object pixels (> 127) in the mask; `None` without a mask.
    pub mask_area: Option<u64>,
    /// The mask touches the image border: the object may be partly out of view.
    pub touches_border: bool,
}

/// Summary of a valid scan.
#[derive(Debug, Clone, Serialize)]
pub struct ScanReport {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distorted: bool,
    pub masks: usize,
    pub gt_poses: bool,
    pub gt_mesh: bool,
    pub per_frame: Vec<FrameReport>,
}

impl ScanReport {
    /// Frames whose mask is empty: training skips them.
    pub fn empty_mask_frames(&self) -> Vec<usize> {
        self.per_frame.iter().enumerate().filter(|(_, f)| f.mask_area == Some(0)).map(|(i, _)| i).collect()
    }
}

impl Scan {
    /// Decodes every frame and mask (in parallel) and checks the ground truth. Returns the first problem
    /// in frame order, so the message is the same on every run.
    pub fn validate(&self) -> Result<ScanReport, ScanError> {
        let per_frame: Vec<Result<FrameReport, ScanError>> = (0..self.len())
            .into_par_iter()
            .map(|i| {
                self.load_frame(i)?;
                let mask = self.load_mask(i)?;
                let (w, h) = (self.camera.intrinsics.width, self.camera.intrinsics.height);
                let touches_border = mask.as_ref().is_some_and(|m| {
                    m.enumerate_pixels().any(|(x, y, p)| p.0[0] > 127 && (x == 0 || y == 0 || x + 1 == w || y + 1 == h))
                });
                Ok(FrameReport {
                    stem: self.frames[i].stem.clone(),
                    mask_area: mask.map(|m| m.pixels().filter(|p| p.0[0] > 127).count() as u64),
                    touches_border,
                })
            })
            .collect();
        let per_frame = per_frame.into_iter().collect::<Result<Vec<_>, _>>()?;
        self.gt_poses()?;
        if let Some(path) = self.gt_mesh_path() {
            TriMesh::load(&path)?;
        }
        let k = &self.camera.intrinsics;
        Ok(ScanReport {
            frames: self.len(),
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distorted: !self.camera.distortion.is_none(),
            masks: self.mask_count(),
            gt_poses: self.gt_poses_path().is_some(),
            gt_mesh: self.gt_mesh_path().is_some(),
            per_frame,
        })
    }
}
