//! One ONNX model run by tract: its tensors looked up by the names a manifest gives, their declared
//! shapes checked against what the role feeds, and the plan optimised once for those shapes. Inputs
//! whose *values* decide output shapes (SAM's `orig_im_size`) are frozen into the plan: one plan per
//! distinct value, built on first use (a scan's frames share one size, so one plan).

use crate::PluginError;
use crate::manifest::ModelSpec;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;

/// One dimension a role feeds: fixed by the role, or a default used when the model leaves it open.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    Exact(usize),
    Default(usize),
    /// Whatever the model declares (it must declare a number).
    Model,
}

/// An input a role knows how to feed.
#[derive(Debug, Clone)]
pub struct InputWant {
    pub meaning: &'static str,
    pub dims: Vec<Dim>,
    pub required: bool,
    /// Frozen into the plan (its value decides shapes); the value to check the model with at load.
    pub frozen: Option<Vec<f32>>,
}

impl InputWant {
    pub fn new(meaning: &'static str, dims: Vec<Dim>, required: bool) -> Self {
        Self { meaning, dims, required, frozen: None }
    }
}

type Plan = Arc<TypedRunnableModel>;

/// An output a role reads.
#[derive(Debug, Clone, Copy)]
pub struct OutputWant {
    pub meaning: &'static str,
    pub required: bool,
}

#[derive(Debug)]
pub struct OnnxModel {
    pub path: PathBuf,
    /// The model with its inputs named and shaped, before optimisation.
    base: InferenceModel,
    /// Optimised plans by the bits of the frozen inputs' values (one key, empty, when none is frozen).
    plans: Mutex<Vec<(Vec<u32>, Plan)>>,
    /// Meanings of the frozen inputs.
    frozen: Vec<&'static str>,
    /// Meanings of the inputs in the order `run` takes them, with their shapes and element types.
    inputs: Vec<(&'static str, Vec<usize>, DatumType)>,
    /// Meanings of the outputs in the order `run` returns them.
    outputs: Vec<&'static str>,
}

fn shape_text(dims: &[String]) -> String {
    format!("[{}]", dims.join(", "))
}

impl OnnxModel {
    /// Loads `spec` (a model of the plugin at `manifest`) for a role that feeds `wants` and reads
    /// `reads`. Every tensor the manifest names must exist with a compatible declared shape.
    pub fn load(
        manifest: &Path,
        model_path: &Path,
        spec: &ModelSpec,
        wants: &[InputWant],
        reads: &[OutputWant],
    ) -> Result<Self, PluginError> {
        let bad_manifest = |reason: String| PluginError::Manifest { path: manifest.to_path_buf(), reason };
        let file = spec.file.display().to_string();
        for (meaning, keys, allowed) in [
            ("input", spec.inputs.keys().collect::<Vec<_>>(), wants.iter().map(|w| w.meaning).collect::<Vec<_>>()),
            ("output", spec.outputs.keys().collect(), reads.iter().map(|r| r.meaning).collect()),
        ] {
            if let Some(unknown) = keys.iter().find(|k| !allowed.contains(&k.as_str())) {
                return Err(bad_manifest(format!(
                    "{file}: unknown {meaning} {unknown:?}; this model's {meaning}s are {}",
                    allowed.join(", ")
                )));
            }
        }
        if let Some(w) = wants.iter().find(|w| w.required && !spec.inputs.contains_key(w.meaning)) {
            return Err(bad_manifest(format!("{file}: \"inputs\" needs {:?} (the model's tensor name)", w.meaning)));
        }
        if let Some(r) = reads.iter().find(|r| r.required && !spec.outputs.contains_key(r.meaning)) {
            return Err(bad_manifest(format!("{file}: \"outputs\" needs {:?} (the model's tensor name)", r.meaning)));
        }
        if !model_path.is_file() {
            return Err(PluginError::ModelFile { path: model_path.to_path_buf(), manifest: manifest.to_path_buf() });
        }
        let load_err = |e: TractError| PluginError::Load { path: model_path.to_path_buf(), reason: format!("{e:#}") };
        let mut model = tract_onnx::onnx().model_for_path(model_path).map_err(load_err)?;

        // The model's inputs by name, each mapped to the meaning the manifest gives it.
        let mut declared = Vec::new();
        for (ix, outlet) in model.input_outlets().map_err(load_err)?.iter().enumerate() {
            declared.push((model.node(outlet.node).name.clone(), model.input_fact(ix).map_err(load_err)?.clone()));
        }
        let available = || declared.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>().join(", ");
        let mut inputs = Vec::new();
        for want in wants {
            let Some(name) = spec.inputs.get(want.meaning) else { continue };
            let Some((_, fact)) = declared.iter().find(|(n, _)| n == name) else {
                return Err(PluginError::Tensor {
                    path: model_path.to_path_buf(),
                    reason: format!(
                        "no input tensor `{name}` ({}); the model's inputs are {}",
                        want.meaning,
                        available()
                    ),
                });
            };
            let shape = resolve_shape(fact, &want.dims).map_err(|(model_dims, wanted)| PluginError::Shape {
                path: model_path.to_path_buf(),
                tensor: name.clone(),
                meaning: want.meaning.to_string(),
                model: model_dims,
                expected: wanted,
            })?;
            let dt = fact.datum_type.concretize().unwrap_or(DatumType::F32);
            inputs.push((want.meaning, name.clone(), shape, dt, want.frozen.clone()));
        }
        for (name, _) in &declared {
            if !spec.inputs.values().any(|v| v == name) {
                return Err(PluginError::Tensor {
                    path: model_path.to_path_buf(),
                    reason: format!(
                        "the model has an input `{name}` that the manifest gives no meaning (its inputs: {})",
                        available()
                    ),
                });
            }
        }
        model.set_input_names(inputs.iter().map(|(_, n, _, _, _)| n.as_str())).map_err(load_err)?;
        for (ix, (_, _, shape, dt, _)) in inputs.iter().enumerate() {
            model.set_input_fact(ix, InferenceFact::dt_shape(*dt, shape.as_slice())).map_err(load_err)?;
        }

        let output_labels: Vec<String> = model
            .output_outlets()
            .map_err(load_err)?
            .iter()
            .map(|o| model.outlet_label(*o).map_or_else(|| model.node(o.node).name.clone(), str::to_string))
            .collect();
        let mut outputs = Vec::new();
        let mut output_names = Vec::new();
        for read in reads {
            let Some(name) = spec.outputs.get(read.meaning) else { continue };
            if !output_labels.contains(name) {
                return Err(PluginError::Tensor {
                    path: model_path.to_path_buf(),
                    reason: format!(
                        "no output tensor `{name}` ({}); the model's outputs are {}",
                        read.meaning,
                        output_labels.join(", ")
                    ),
                });
            }
            outputs.push(read.meaning);
            output_names.push(name.clone());
        }
        model.select_outputs_by_name(&output_names).map_err(load_err)?;
        let trial: Vec<Vec<f32>> = inputs.iter().filter_map(|i| i.4.clone()).collect();
        let this = Self {
            path: model_path.to_path_buf(),
            base: model,
            plans: Mutex::new(Vec::new()),
            frozen: inputs.iter().filter(|i| i.4.is_some()).map(|i| i.0).collect(),
            inputs: inputs.into_iter().map(|(m, _, s, dt, _)| (m, s, dt)).collect(),
            outputs,
        };
        // Optimise now, so that a model tract cannot run fails at load, not at the first frame.
        this.plan(&trial)?;
        Ok(this)
    }

    /// The plan for these values of the frozen inputs, optimised on first use.
    fn plan(&self, frozen: &[Vec<f32>]) -> Result<Plan, PluginError> {
        let key: Vec<u32> = frozen.iter().flatten().map(|v| v.to_bits()).collect();
        if let Ok(plans) = self.plans.lock()
            && let Some((_, plan)) = plans.iter().find(|(k, _)| *k == key)
        {
            return Ok(plan.clone());
        }
        let fail = |e: TractError| PluginError::Load {
            path: self.path.clone(),
            reason: format!("tract cannot run it with the shapes the manifest implies: {e:#}"),
        };
        let mut model = self.base.clone();
        let mut values = frozen.iter();
        for (ix, (meaning, shape, dt)) in self.inputs.iter().enumerate() {
            if !self.frozen.contains(meaning) {
                continue;
            }
            let value = values.next().cloned().unwrap_or_default();
            let tensor =
                Tensor::from_shape(shape, &value).and_then(|t| Ok(t.cast_to_dt(*dt)?.into_owned())).map_err(fail)?;
            model.set_input_fact(ix, InferenceFact::from(tensor)).map_err(fail)?;
        }
        let plan = model.into_optimized().and_then(|m| m.into_runnable()).map_err(fail)?;
        if let Ok(mut plans) = self.plans.lock() {
            plans.push((key, plan.clone()));
        }
        Ok(plan)
    }

    /// The shape the model takes for an input (None when the manifest does not map it).
    pub fn input_shape(&self, meaning: &str) -> Option<&[usize]> {
        self.inputs.iter().find(|(m, _, _)| *m == meaning).map(|(_, s, _)| s.as_slice())
    }

    pub fn has_output(&self, meaning: &str) -> bool {
        self.outputs.contains(&meaning)
    }

    /// The shape of an output when the optimised model knows it before running.
    pub fn output_shape(&self, meaning: &str) -> Option<Vec<usize>> {
        let ix = self.outputs.iter().position(|m| *m == meaning)?;
        let plan = self.plans.lock().ok()?.first()?.1.clone();
        let fact = plan.model().output_fact(ix).ok()?;
        fact.shape.as_concrete().map(<[usize]>::to_vec)
    }

    /// Runs the model. `feed` gives each mapped input's data (f32, cast to the model's element type).
    pub fn run(&self, feed: &dyn Fn(&str, &[usize]) -> Vec<f32>) -> Result<Outputs, PluginError> {
        let run_err = |reason: String| PluginError::Run { path: self.path.clone(), reason };
        let mut values = TVec::new();
        let mut frozen = Vec::new();
        for (meaning, shape, dt) in &self.inputs {
            let data = feed(meaning, shape);
            if self.frozen.contains(meaning) {
                frozen.push(data.clone());
            }
            let tensor = Tensor::from_shape(shape, &data).map_err(|e| run_err(format!("input {meaning}: {e:#}")))?;
            let tensor = tensor.cast_to_dt(*dt).map_err(|e| run_err(format!("input {meaning}: {e:#}")))?.into_owned();
            values.push(tensor.into_tvalue());
        }
        let results = self.plan(&frozen)?.run(values).map_err(|e| run_err(format!("{e:#}")))?;
        let mut outputs = Vec::new();
        for (meaning, value) in self.outputs.iter().zip(results) {
            let tensor = value.into_tensor();
            let data: Vec<f32> = tensor
                .cast_to::<f32>()
                .and_then(|t| Ok(t.to_plain_array_view::<f32>()?.iter().copied().collect()))
                .map_err(|e| run_err(format!("output {meaning}: {e:#}")))?;
            outputs.push(Output { meaning, shape: tensor.shape().to_vec(), data });
        }
        Ok(Outputs { path: self.path.clone(), outputs })
    }
}

/// The shape a role feeds for one input, checked against the model's declaration: on a mismatch, the
/// model's and the role's shapes as text.
fn resolve_shape(fact: &InferenceFact, wants: &[Dim]) -> Result<Vec<usize>, (String, String)> {
    let declared: Option<Vec<Option<usize>>> = if fact.shape.is_open() {
        None
    } else {
        Some(
            fact.shape
                .dims()
                .map(|d| d.concretize().and_then(|d| d.to_i64().ok()).and_then(|d| usize::try_from(d).ok()))
                .collect(),
        )
    };
    let model_text = || match &declared {
        None => "[any rank]".to_string(),
        Some(dims) => shape_text(&dims.iter().map(|d| d.map_or("?".into(), |d| d.to_string())).collect::<Vec<_>>()),
    };
    let want_text = || {
        shape_text(
            &wants
                .iter()
                .map(|w| match w {
                    Dim::Exact(n) => n.to_string(),
                    Dim::Default(_) | Dim::Model => "N".into(),
                })
                .collect::<Vec<_>>(),
        )
    };
    if let Some(dims) = &declared
        && dims.len() != wants.len()
    {
        return Err((model_text(), want_text()));
    }
    let mut shape = Vec::with_capacity(wants.len());
    for (k, want) in wants.iter().enumerate() {
        let model_dim = declared.as_ref().and_then(|d| d[k]);
        let dim = match (*want, model_dim) {
            (Dim::Exact(n), Some(m)) if n != m => return Err((model_text(), want_text())),
            (Dim::Exact(n), _) => n,
            (Dim::Default(_) | Dim::Model, Some(m)) => m,
            (Dim::Default(n), None) => n,
            (Dim::Model, None) => {
                return Err((model_text(), format!("{} (dimension {k} must be fixed by the model)", want_text())));
            }
        };
        shape.push(dim);
    }
    Ok(shape)
}

/// A model's outputs, by meaning.
#[derive(Debug)]
pub struct Outputs {
    path: PathBuf,
    outputs: Vec<Output>,
}

#[derive(Debug)]
pub struct Output {
    pub meaning: &'static str,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl Outputs {
    pub fn get(&self, meaning: &str) -> Option<&Output> {
        self.outputs.iter().find(|o| o.meaning == meaning)
    }

    /// An output the role requires (the loader checked the manifest maps it).
    pub fn require(&self, meaning: &str) -> Result<&Output, PluginError> {
        self.get(meaning).ok_or_else(|| PluginError::Run {
            path: self.path.clone(),
            reason: format!("the model returned no {meaning} output"),
        })
    }

    /// An error about an output's shape, naming the model and the tensor.
    pub fn bad_shape(&self, output: &Output, expected: &str) -> PluginError {
        PluginError::Run {
            path: self.path.clone(),
            reason: format!("output {} has shape {:?}; expected {expected}", output.meaning, output.shape),
        }
    }
}

impl Outputs {
    /// The model file the outputs came from.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
