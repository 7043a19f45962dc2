//! Fitting frames into a model's input size and back: image and mask tensors, pixel coordinates in
//! both directions, and mask logits resampled to the frame.

use crate::manifest::{Layout, Manifest, Resize};
use fmov_core::masks::Mask;
use image::imageops::{FilterType, resize};
use image::{GrayImage, ImageBuffer, Luma, RgbImage};

/// Where a frame of `width` x `height` lands in the model's input: scaled by (sx, sy) into the
/// top-left `content` rectangle of the input, the rest zero padding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputFrame {
    pub width: usize,
    pub height: usize,
    pub input: [usize; 2],
    pub content: [usize; 2],
    pub scale: [f64; 2],
}

impl InputFrame {
    pub fn new(manifest: &Manifest, width: usize, height: usize) -> Self {
        let input = manifest.input_size;
        let content = match manifest.resize {
            Resize::Stretch => input,
            Resize::LongestSide => {
                let s = input[0].min(input[1]) as f64 / width.max(height) as f64;
                [((width as f64 * s).round() as usize).max(1), ((height as f64 * s).round() as usize).max(1)]
            }
        };
        let scale = [content[0] as f64 / width as f64, content[1] as f64 / height as f64];
        Self { width, height, input, content, scale }
    }

    /// Frame pixel (centres at integers) -> model input pixel.
    pub fn to_input(&self, x: f64, y: f64) -> (f64, f64) {
        ((x + 0.5) * self.scale[0] - 0.5, (y + 0.5) * self.scale[1] - 0.5)
    }

    /// Model input pixel -> frame pixel.
    pub fn to_frame(&self, u: f64, v: f64) -> (f64, f64) {
        ((u + 0.5) / self.scale[0] - 0.5, (v + 0.5) / self.scale[1] - 0.5)
    }

    fn tensor(&self, channels: usize, layout: Layout, value: impl Fn(usize, usize, usize) -> f32) -> Vec<f32> {
        let [w, h] = self.input;
        let mut out = vec![0.0; channels * w * h];
        for y in 0..self.content[1].min(h) {
            for x in 0..self.content[0].min(w) {
                for c in 0..channels {
                    let ix = match layout {
                        Layout::Nchw => (c * h + y) * w + x,
                        Layout::Nhwc => (y * w + x) * channels + c,
                    };
                    out[ix] = value(x, y, c);
                }
            }
        }
        out
    }

    /// An RGB frame as the model's normalised image tensor (padding stays 0, as SAM pads).
    pub fn rgb_tensor(&self, manifest: &Manifest, image: &RgbImage) -> Vec<f32> {
        let small = resize(image, self.content[0] as u32, self.content[1] as u32, FilterType::Triangle);
        let n = &manifest.normalise;
        self.tensor(3, manifest.layout, |x, y, c| {
            (f32::from(small.get_pixel(x as u32, y as u32).0[c]) / 255.0 - n.mean[c]) / n.std[c]
        })
    }

    /// A grey frame (levels 0..255, row-major) as the model's normalised one-channel tensor.
    pub fn grey_tensor(&self, manifest: &Manifest, grey: &[f32]) -> Vec<f32> {
        // In 0..1: the image crate clamps float pixels to that range when resampling.
        let full = ImageBuffer::<Luma<f32>, _>::from_fn(self.width as u32, self.height as u32, |x, y| {
            Luma([grey[y as usize * self.width + x as usize] / 255.0])
        });
        let small = resize(&full, self.content[0] as u32, self.content[1] as u32, FilterType::Triangle);
        let n = &manifest.normalise;
        self.tensor(1, manifest.layout, |x, y, _| (small.get_pixel(x as u32, y as u32).0[0] - n.mean[0]) / n.std[0])
    }

    /// A mask as a one-channel tensor of 0 (background) .. 1 (object), area-averaged on downscaling.
    pub fn mask_tensor(&self, layout: Layout, mask: &Mask) -> Vec<f32> {
        let full = GrayImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            Luma([if mask.data[y as usize * self.width + x as usize] { 255 } else { 0 }])
        });
        let small = resize(&full, self.content[0] as u32, self.content[1] as u32, FilterType::Triangle);
        self.tensor(1, layout, |x, y, _| f32::from(small.get_pixel(x as u32, y as u32).0[0]) / 255.0)
    }

    /// A logits plane of `out_w` x `out_h` back to a frame mask. The plane covers the frame itself when it
    /// has the frame's size (SAM given `orig_im_size`), else the model input at out_w / input_w.
    pub fn logits_to_mask(&self, plane: &[f32], out_w: usize, out_h: usize, threshold: f32) -> Mask {
        let mut mask = Mask::empty(self.width, self.height);
        let same = out_w == self.width && out_h == self.height;
        let r = [out_w as f64 / self.input[0] as f64, out_h as f64 / self.input[1] as f64];
        for y in 0..self.height {
            for x in 0..self.width {
                let (u, v) = if same {
                    (x as f64, y as f64)
                } else {
                    let (u, v) = self.to_input(x as f64, y as f64);
                    ((u + 0.5) * r[0] - 0.5, (v + 0.5) * r[1] - 0.5)
                };
                mask.data[y * self.width + x] = bilinear(plane, out_w, out_h, u, v) > threshold;
            }
        }
        mask
    }
}

/// Height and width of the planes of a mask-logits tensor: its last two dimensions, or for NHWC
/// models with a trailing channel of 1 ([1, H, W, 1]) the two before it. None when it has no plane.
pub fn plane_size(shape: &[usize], layout: Layout) -> Option<(usize, usize)> {
    let dims = match (layout, shape) {
        (Layout::Nhwc, [.., h, w, 1]) => (*h, *w),
        (_, [.., h, w]) => (*h, *w),
        _ => return None,
    };
    (dims.0 > 0 && dims.1 > 0).then_some(dims)
}

/// Bilinear sample of a row-major plane, clamped at the borders.
fn bilinear(plane: &[f32], w: usize, h: usize, u: f64, v: f64) -> f32 {
    let u = u.clamp(0.0, (w - 1) as f64);
    let v = v.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (u.floor() as usize, v.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((u - x0 as f64) as f32, (v - y0 as f64) as f32);
    let at = |x: usize, y: usize| plane[y * w + x];
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    top * (1.0 - fy) + bottom * fy
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(resize: Resize, size: [usize; 2]) -> Manifest {
        let text = r#"{"format":"fmov-plugin","version":1,"role":"propagator","name":"t","input_size":[1,1],
            "normalise":{"mean":[0,0,0],"std":[1,1,1]},"model":{"file":"m.onnx","inputs":{},"outputs":{}}}"#;
        let mut m: Manifest = serde_json::from_str(text).expect("manifest");
        m.resize = resize;
        m.input_size = size;
        m
    }

    #[test]
    fn coordinates_round_trip_and_keep_pixel_centres() {
        for resize in [Resize::Stretch, Resize::LongestSide] {
            let f = InputFrame::new(&manifest(resize, [32, 32]), 64, 48);
            let (u, v) = f.to_input(10.0, 7.0);
            let (x, y) = f.to_frame(u, v);
            assert!((x - 10.0).abs() < 1e-12 && (y - 7.0).abs() < 1e-12);
            // The frame's outer edge maps to the content's outer edge.
            let (u, v) = f.to_input(63.5, 47.5);
            assert!((u - (f.content[0] as f64 - 0.5)).abs() < 1e-9, "{resize:?} {u}");
            assert!((v - (f.content[1] as f64 - 0.5)).abs() < 1e-9, "{resize:?} {v}");
        }
        let f = InputFrame::new(&manifest(Resize::LongestSide, [32, 32]), 64, 48);
        assert_eq!(f.content, [32, 24], "SAM keeps the aspect ratio and pads the bottom");
    }

    #[test]
    fn logits_planes_are_found_in_either_layout() {
        assert_eq!(plane_size(&[1, 1, 48, 64], Layout::Nchw), Some((48, 64)));
        assert_eq!(plane_size(&[1, 3, 48, 64], Layout::Nchw), Some((48, 64)));
        assert_eq!(plane_size(&[1, 48, 64, 1], Layout::Nhwc), Some((48, 64)));
        assert_eq!(plane_size(&[64], Layout::Nchw), None);
        assert_eq!(plane_size(&[1, 0, 64], Layout::Nchw), None);
    }

    #[test]
    fn a_mask_survives_the_trip_through_a_smaller_input() {
        let f = InputFrame::new(&manifest(Resize::LongestSide, [32, 32]), 64, 48);
        let mut mask = Mask::empty(64, 48);
        for y in 10..30 {
            for x in 20..50 {
                mask.data[y * 64 + x] = true;
            }
        }
        let logits: Vec<f32> = f.mask_tensor(Layout::Nchw, &mask).iter().map(|v| v - 0.5).collect();
        let back = f.logits_to_mask(&logits, 32, 32, 0.0);
        assert!(back.iou(&mask) > 0.95, "iou {}", back.iou(&mask));
        // Padding rows (below the content) never come back as object.
        assert!(logits[28 * 32..].iter().all(|v| *v < 0.0));
    }
}
