//! Object masks (METHOD.md, step 1): a click segmenter, a mask tracker that carries a mask through
//! the video, and keyframes of user corrections that propagation never overwrites.

pub mod distance;
pub mod gmm;
pub mod history;
pub mod keyframe;
pub mod maxflow;
pub mod motion;
pub mod propagate;
pub mod segment;
pub mod track;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum MaskError {
    #[error("no object click: give at least one positive click (--click X,Y) on the object")]
    NoObjectClick,
    #[error("click ({x}, {y}) is outside the {width} x {height} image")]
    ClickOutside { x: f32, y: f32, width: usize, height: usize },
    #[error("mask of {} x {} for an image of {} x {}", found.0, found.1, expected.0, expected.1)]
    SizeMismatch { expected: (usize, usize), found: (usize, usize) },
    #[error("frame {frame}: {reason}")]
    Frame { frame: usize, reason: String },
    #[error("cancelled; the masks already written are kept")]
    Cancelled,
    /// A plugin model failed (the message names the model file and what to do).
    #[error("{0}")]
    Model(String),
}

/// A click on a frame: a positive one on the object, a negative one on what is not the object.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Click {
    pub x: f32,
    pub y: f32,
    pub positive: bool,
}

/// A binary mask, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub data: Vec<bool>,
}

impl Mask {
    pub fn empty(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![false; width * height] }
    }

    pub fn from_grey(img: &image::GrayImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.pixels().map(|p| p.0[0] > 127).collect(),
        }
    }

    pub fn to_grey(&self) -> image::GrayImage {
        let mut img = image::GrayImage::new(self.width as u32, self.height as u32);
        for (p, &m) in img.pixels_mut().zip(&self.data) {
            p.0[0] = if m { 255 } else { 0 };
        }
        img
    }

    pub fn area(&self) -> usize {
        self.data.iter().filter(|m| **m).count()
    }

    /// (x0, y0, x1, y1), inclusive; None when empty.
    pub fn bounding_box(&self) -> Option<(usize, usize, usize, usize)> {
        distance::bounding_box(&self.data, self.width)
    }

    /// Intersection over union with another mask of the same size (1 when both are empty).
    pub fn iou(&self, other: &Mask) -> f64 {
        let inter = self.data.iter().zip(&other.data).filter(|(a, b)| **a && **b).count();
        let union = self.data.iter().zip(&other.data).filter(|(a, b)| **a || **b).count();
        if union == 0 { 1.0 } else { inter as f64 / union as f64 }
    }
}
