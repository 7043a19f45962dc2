//! The scene's fields in the normalised object frame (object inside the unit sphere):
//! SDF = a one-channel voxel grid; colour = a feature grid + a tiny MLP of (features, normal, view).

use super::grid::{Cell, Grid};
use super::mlp::{Mlp, MlpScratch};
use nalgebra::Vector3;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Sizes of the fields.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct FieldConfig {
    /// SDF grid resolution at the start of coarse-to-fine training.
    pub sdf_res: usize,
    pub colour_res: usize,
    pub colour_features: usize,
    pub colour_hidden: usize,
    /// Radius of the initial sphere.
    pub init_radius: f32,
    /// Colour may depend on the viewing direction. Off (pose-free training), it sees the view only
    /// through the cosine between normal and view: shading from a light near the camera is still
    /// expressible, but a view-dependent colour that imitates a small turn of the object is not.
    #[serde(default = "yes")]
    pub view_dependent: bool,
}

impl FieldConfig {
    /// NeuS's initial variance (inv_s = exp(3) = 20): a soft surface that any first view can move.
    pub const INITIAL_VARIANCE: f32 = 0.3;
}

fn yes() -> bool {
    true
}

impl Default for FieldConfig {
    fn default() -> Self {
        Self {
            sdf_res: 64,
            colour_res: 64,
            colour_features: 8,
            colour_hidden: 32,
            init_radius: 0.5,
            view_dependent: true,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Fields {
    pub sdf: Grid,
    pub colour: Grid,
    pub mlp: Mlp,
    /// NeuS sharpness: inv_s = exp(10 * variance).
    pub variance: f32,
    #[serde(default = "yes")]
    pub view_dependent: bool,
}

/// Input width of the colour MLP: features, normal, view direction.
pub fn colour_input_size(features: usize) -> usize {
    features + 6
}

impl Fields {
    /// A sphere SDF, zero colour features, a fresh colour MLP.
    pub fn new(config: &FieldConfig, rng: &mut impl Rng) -> Self {
        let r = config.init_radius;
        let sdf = Grid::new(config.sdf_res, 1, |p| vec![(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r]);
        let colour = Grid::new(config.colour_res, config.colour_features, |_| vec![0.0; config.colour_features]);
        let mlp = Mlp::new(&[colour_input_size(config.colour_features), config.colour_hidden, 3], 0.0, rng);
        Self { sdf, colour, mlp, variance: FieldConfig::INITIAL_VARIANCE, view_dependent: config.view_dependent }
    }

    pub fn inv_s(&self) -> f32 {
        (10.0 * self.variance).exp().min(1.0e4)
    }

    /// SDF value only (for coarse sampling, occupancy and meshing).
    #[inline]
    pub fn sdf_at(&self, x: &Vector3<f32>) -> f32 {
        self.sdf.value(&self.sdf.cell(x), 0)
    }

    /// Resamples the SDF grid at a new resolution (coarse-to-fine).
    pub fn upsample_sdf(&mut self, res: usize) {
        let old = self.sdf.clone();
        self.sdf = Grid::new(res, 1, |p| vec![old.value(&old.cell(&Vector3::from(p)), 0)]);
    }

    pub fn upsample_colour(&mut self, res: usize) {
        let old = self.colour.clone();
        let ch = old.channels;
        self.colour = Grid::new(res, ch, |p| {
            let mut v = vec![0.0; ch];
            old.values(&old.cell(&Vector3::from(p)), &mut v);
            v
        });
    }
}

/// What the forward pass computes at one sample before the colour MLP, kept for its backward pass.
#[derive(Debug, Clone)]
pub struct PointEval {
    pub sdf_cell: Cell,
    pub colour_cell: Cell,
    pub sdf: f32,
    pub gradient: Vector3<f32>,
}

/// Per-thread buffers for colour evaluation.
#[derive(Debug, Clone)]
pub struct EvalScratch {
    pub input: Vec<f32>,
    pub mlp: MlpScratch,
}

impl EvalScratch {
    pub fn new(fields: &Fields) -> Self {
        Self { input: vec![0.0; fields.mlp.input_size()], mlp: fields.mlp.scratch() }
    }
}

impl Fields {
    /// SDF and its gradient at `x`; writes the colour MLP's input for the view `view` into
    /// `mlp_input` (features, normal, view), which the caller runs alone or in a batch.
    pub fn geometry(&self, x: &Vector3<f32>, view: &Vector3<f32>, mlp_input: &mut [f32]) -> PointEval {
        let mut point = self.sdf_point(x);
        self.colour_input(x, view, &mut point, mlp_input);
        point
    }

    /// The SDF part of [`Self::geometry`]: its `colour_cell` is a placeholder until
    /// [`Self::colour_input`] fills it in.
    pub fn sdf_point(&self, x: &Vector3<f32>) -> PointEval {
        let sdf_cell = self.sdf.cell(x);
        let sdf = self.sdf.value(&sdf_cell, 0);
        let gradient = self.sdf.gradient(&sdf_cell, 0);
        PointEval { sdf_cell, colour_cell: sdf_cell, sdf, gradient }
    }

    /// The colour part of [`Self::geometry`] for a point from [`Self::sdf_point`].
    pub fn colour_input(&self, x: &Vector3<f32>, view: &Vector3<f32>, point: &mut PointEval, mlp_input: &mut [f32]) {
        point.colour_cell = self.colour.cell(x);
        let f = self.colour.channels;
        self.colour.values(&point.colour_cell, &mut mlp_input[..f]);
        let n = point.gradient / point.gradient.norm().max(1e-6);
        mlp_input[f..f + 3].copy_from_slice(n.as_slice());
        let view = if self.view_dependent { *view } else { Vector3::new(n.dot(view), 0.0, 0.0) };
        mlp_input[f + 3..f + 6].copy_from_slice(view.as_slice());
    }

    /// Colour at `x` seen along `view`.
    pub fn colour_at(&self, x: &Vector3<f32>, view: &Vector3<f32>, scratch: &mut EvalScratch) -> [f32; 3] {
        self.geometry(x, view, &mut scratch.input);
        let out = self.mlp.forward(&scratch.input, &mut scratch.mlp);
        [out[0], out[1], out[2]]
    }
}
