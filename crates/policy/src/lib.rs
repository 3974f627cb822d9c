//! Exported Corral policies in pure Rust.
//!
//! `corral export CHECKPOINT --onnx DIR` writes one ONNX actor per robot kind and a
//! `manifest.json` (format `corral-onnx/v1`); this crate loads them with
//! [tract](https://github.com/sonos/tract) (nothing to download or link at run time) so the
//! env server can drive frozen opponents and deployed robots without Python.
//!
//! Each actor maps a batch of one kind's observations (the simulator's layout: `grid` u8
//! `(B, S, S)` bit masks, `vec` f32 `(B, V)`, per entity list `name` f32 `(B, K, F)` and
//! `name_mask` bool `(B, K)`) to the deterministic action `tanh(mean)` f32 `(B, A)` in
//! `[-1, 1]`, which the simulator scales to the kind's limits.
//!
//! ```no_run
//! use corral_policy::{Input, OnnxPolicy};
//! let policy = OnnxPolicy::load("runs/demo/onnx")?;
//! let catcher = policy.actor("catcher").expect("the export has catchers");
//! # let (grid, vec, runners, mask) = (vec![0u8; 2 * 20 * 20], vec![0f32; 2 * 9], vec![0f32; 2 * 7], vec![false; 2]);
//! let actions = catcher.act(2, &[Input::U8(&grid), Input::F32(&vec), Input::F32(&runners), Input::Bool(&mask)])?;
//! # Ok::<(), corral_policy::PolicyError>(())
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;
use tract_onnx::tract_hir::internal::DimLike;

/// The manifest format this crate reads.
pub const FORMAT: &str = "corral-onnx/v1";

/// Why a policy could not be loaded or run; every message names the file, kind or input.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: not a corral-onnx manifest: {message}")]
    Manifest { path: PathBuf, message: String },
    /// The manifest has another format tag.
    #[error("{path}: format {found:?}, this build reads {FORMAT:?} (re-export with `corral export`)")]
    Format { path: PathBuf, found: String },
    /// tract could not load or optimise an actor.
    #[error("{path}: cannot load the ONNX actor of kind {kind}: {message}")]
    Load { path: PathBuf, kind: String, message: String },
    /// An input has the wrong dtype or length.
    #[error("kind {kind}: input {input}: {message}")]
    Input { kind: String, input: String, message: String },
    /// Inference failed.
    #[error("kind {kind}: inference failed: {message}")]
    Run { kind: String, message: String },
    /// The policy was exported for observations of another layout.
    #[error("policy {dir} does not fit scenario {scenario}: {mismatch}")]
    Mismatch { dir: PathBuf, scenario: String, mismatch: String },
}

/// Element type of an actor input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    /// Grid bit masks.
    Uint8,
    /// Vector observations and entity lists.
    Float32,
    /// Entity masks.
    Bool,
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DType::Uint8 => "uint8",
            DType::Float32 => "float32",
            DType::Bool => "bool",
        })
    }
}

/// Name, dtype and shape (`-1` for the batch axis) of one actor input or output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorSpec {
    pub name: String,
    pub dtype: DType,
    pub shape: Vec<i64>,
}

impl TensorSpec {
    /// Elements per batch row (the product of the non-batch axes).
    pub fn row_len(&self) -> usize {
        self.shape.iter().skip(1).map(|&d| d.max(0) as usize).product()
    }
}

/// One entity list of a kind's observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EntityLayout {
    pub name: String,
    pub capacity: usize,
    pub fields: Vec<String>,
}

/// A kind's observation and action layout, as the env spec states it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindLayout {
    pub kind: String,
    pub count: usize,
    pub act_dim: usize,
    pub act_fields: Vec<String>,
    pub grid_size: usize,
    pub grid_cell: f32,
    pub grid_north_up: bool,
    pub vec_fields: Vec<String>,
    pub entities: Vec<EntityLayout>,
}

/// One kind's entry of the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindEntry {
    /// ONNX file, relative to the manifest.
    pub file: String,
    /// Robots of the kind in the export's scenario.
    pub count: usize,
    /// Inputs in the graph's order.
    pub inputs: Vec<TensorSpec>,
    /// The `action` output.
    pub output: TensorSpec,
    /// The kind's layout in the export's env spec.
    pub layout: KindLayout,
    /// Largest |onnxruntime − PyTorch| of the export's check.
    #[serde(default)]
    pub check_max_abs_diff: Option<f64>,
}

/// `manifest.json` of an export.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    /// Scenario id of the export.
    pub scenario_id: String,
    /// Observation layout version of the simulator that exported it (`corral/v1`).
    pub layout_version: String,
    /// Grid categories in bit order.
    pub categories: Vec<String>,
    /// Policy period in s (the scenario's dt).
    pub dt: f32,
    #[serde(default)]
    pub checkpoint: Option<String>,
    pub opset: u32,
    /// Actors by kind.
    pub kinds: BTreeMap<String, KindEntry>,
    /// Recorded observations with the reference actions (`samples.safetensors`), if written.
    #[serde(default)]
    pub samples: Option<String>,
}

impl Manifest {
    /// Reads and checks `path` (a `manifest.json`).
    pub fn read(path: &Path) -> Result<Self, PolicyError> {
        let text = std::fs::read_to_string(path).map_err(|source| PolicyError::Io { path: path.into(), source })?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| PolicyError::Manifest { path: path.into(), message: e.to_string() })?;
        let found = value.get("format").and_then(|f| f.as_str()).unwrap_or("<none>").to_string();
        if found != FORMAT {
            return Err(PolicyError::Format { path: path.into(), found });
        }
        let manifest: Manifest = serde_json::from_value(value)
            .map_err(|e| PolicyError::Manifest { path: path.into(), message: e.to_string() })?;
        for (kind, entry) in &manifest.kinds {
            if entry.layout.kind != *kind {
                let message = format!("entry {kind:?} holds the layout of kind {:?}", entry.layout.kind);
                return Err(PolicyError::Manifest { path: path.into(), message });
            }
            if entry.inputs.iter().any(|i| i.shape.first() != Some(&-1)) || entry.output.shape.len() != 2 {
                let message = format!("kind {kind}: every input and the output need a leading batch axis (-1)");
                return Err(PolicyError::Manifest { path: path.into(), message });
            }
        }
        Ok(manifest)
    }

    /// The first difference between this export's observation layout and `layouts` (the
    /// kinds of a scenario, by name; kinds the export has no actor for are not compared),
    /// or `None` when every actor can read that scenario's observations. The robot counts
    /// may differ (the actors run per robot); everything a robot observes may not.
    pub fn mismatch(&self, layout_version: &str, categories: &[String], layouts: &BTreeMap<String, KindLayout>) -> Option<String> {
        if self.layout_version != layout_version {
            return Some(format!("observation layout {} (export) vs {layout_version}", self.layout_version));
        }
        if self.categories != categories {
            return Some(format!("grid categories {:?} (export) vs {categories:?}", self.categories));
        }
        for (kind, entry) in &self.kinds {
            let Some(have) = layouts.get(kind) else {
                return Some(format!("the scenario has no {kind} robots"));
            };
            let want = &entry.layout;
            let diff = |what: &str, a: String, b: String| Some(format!("{kind} {what} {a} (export) vs {b}"));
            if want.act_dim != have.act_dim || want.act_fields != have.act_fields {
                return diff("actions", format!("{:?}", want.act_fields), format!("{:?}", have.act_fields));
            }
            if want.grid_size != have.grid_size {
                return diff("grid size", want.grid_size.to_string(), have.grid_size.to_string());
            }
            if (want.grid_cell - have.grid_cell).abs() > 1e-6 {
                return diff("grid cell", format!("{} m", want.grid_cell), format!("{} m", have.grid_cell));
            }
            if want.grid_north_up != have.grid_north_up {
                return diff("grid north-up", want.grid_north_up.to_string(), have.grid_north_up.to_string());
            }
            if want.vec_fields != have.vec_fields {
                return diff("vector fields", format!("{:?}", want.vec_fields), format!("{:?}", have.vec_fields));
            }
            let list = |l: &[EntityLayout]| {
                l.iter().map(|e| format!("{}[{}]{:?}", e.name, e.capacity, e.fields)).collect::<Vec<_>>().join(", ")
            };
            if want.entities != have.entities {
                return diff("entity lists", list(&want.entities), list(&have.entities));
            }
        }
        None
    }
}

/// One input value, flat in row-major order over `(batch, *shape[1..])`.
#[derive(Clone, Copy, Debug)]
pub enum Input<'a> {
    U8(&'a [u8]),
    F32(&'a [f32]),
    Bool(&'a [bool]),
}

impl Input<'_> {
    fn dtype(&self) -> DType {
        match self {
            Input::U8(_) => DType::Uint8,
            Input::F32(_) => DType::Float32,
            Input::Bool(_) => DType::Bool,
        }
    }

    fn len(&self) -> usize {
        match self {
            Input::U8(x) => x.len(),
            Input::F32(x) => x.len(),
            Input::Bool(x) => x.len(),
        }
    }
}

/// The ONNX actor of one kind, optimised for any batch size.
pub struct Actor {
    kind: String,
    entry: KindEntry,
    plan: Arc<TypedRunnableModel>,
}

impl fmt::Debug for Actor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Actor").field("kind", &self.kind).field("inputs", &self.entry.inputs).finish()
    }
}

impl Actor {
    fn load(dir: &Path, kind: &str, entry: &KindEntry) -> Result<Self, PolicyError> {
        let path = dir.join(&entry.file);
        let err = |e: TractError| PolicyError::Load { path: path.clone(), kind: kind.into(), message: format!("{e:#}") };
        // The graph declares its inputs (dtypes, shapes with the symbolic batch axis `batch`
        // of the exporter); they must be the manifest's.
        let mut model = tract_onnx::onnx().model_for_path(&path).map_err(err)?;
        for (i, spec) in entry.inputs.iter().enumerate() {
            let fact = model.input_fact(i).map_err(err)?;
            let dt = match spec.dtype {
                DType::Uint8 => u8::datum_type(),
                DType::Float32 => f32::datum_type(),
                DType::Bool => bool::datum_type(),
            };
            let dims: Option<Vec<Option<usize>>> =
                fact.shape.dims().map(|d| d.concretize().map(|c| c.to_usize().ok())).collect();
            let want: Vec<Option<usize>> =
                spec.shape.iter().map(|&d| if d < 0 { None } else { Some(d as usize) }).collect();
            let ok = fact.datum_type.concretize() == Some(dt) && dims.as_deref().is_some_and(|d| d == want.as_slice());
            if !ok {
                let message = format!("graph input {i} is {fact:?}, the manifest says {} {} {:?}", spec.name, spec.dtype, spec.shape);
                return Err(PolicyError::Load { path: path.clone(), kind: kind.into(), message });
            }
        }
        model.set_output_fact(0, InferenceFact::default()).map_err(err)?;
        let plan = model.into_optimized().and_then(|m| m.into_runnable()).map_err(err)?;
        Ok(Self { kind: kind.into(), entry: entry.clone(), plan })
    }

    /// Kind name.
    pub fn kind(&self) -> &str {
        &self.kind
    }

    /// Inputs in the order `act` takes them.
    pub fn inputs(&self) -> &[TensorSpec] {
        &self.entry.inputs
    }

    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.entry.layout.act_dim
    }

    /// The kind's observation layout.
    pub fn layout(&self) -> &KindLayout {
        &self.entry.layout
    }

    /// Actions `f32 (batch, act_dim)` in `[-1, 1]`, flat, for `batch` robots' observations
    /// given in the order of [`Actor::inputs`].
    pub fn act(&self, batch: usize, inputs: &[Input<'_>]) -> Result<Vec<f32>, PolicyError> {
        let specs = &self.entry.inputs;
        if inputs.len() != specs.len() {
            let names: Vec<&str> = specs.iter().map(|s| s.name.as_str()).collect();
            return Err(self.input_err("*", format!("{} inputs given, the actor takes {} ({names:?})", inputs.len(), specs.len())));
        }
        if batch == 0 {
            return Ok(Vec::new());
        }
        let mut values: TVec<TValue> = tvec![];
        for (spec, input) in specs.iter().zip(inputs) {
            if input.dtype() != spec.dtype {
                return Err(self.input_err(&spec.name, format!("dtype {} given, {} expected", input.dtype(), spec.dtype)));
            }
            let want = batch * spec.row_len();
            if input.len() != want {
                let shape: Vec<String> = spec.shape.iter().skip(1).map(|d| d.to_string()).collect();
                let message = format!("{} values given, {want} expected for ({batch}, {})", input.len(), shape.join(", "));
                return Err(self.input_err(&spec.name, message));
            }
            let mut shape = vec![batch];
            shape.extend(spec.shape.iter().skip(1).map(|&d| d.max(0) as usize));
            let tensor = match input {
                Input::U8(x) => Tensor::from_shape(&shape, x),
                Input::F32(x) => Tensor::from_shape(&shape, x),
                Input::Bool(x) => Tensor::from_shape(&shape, x),
            }
            .map_err(|e| self.input_err(&spec.name, format!("{e:#}")))?;
            values.push(tensor.into_tvalue());
        }
        let out = self.plan.run(values).map_err(|e| PolicyError::Run { kind: self.kind.clone(), message: format!("{e:#}") })?;
        let action = out[0]
            .to_plain_array_view::<f32>()
            .map_err(|e| PolicyError::Run { kind: self.kind.clone(), message: format!("{e:#}") })?;
        if action.shape() != [batch, self.act_dim()] {
            let message = format!("output shape {:?}, expected [{batch}, {}]", action.shape(), self.act_dim());
            return Err(PolicyError::Run { kind: self.kind.clone(), message });
        }
        Ok(action.iter().copied().collect())
    }

    fn input_err(&self, input: &str, message: String) -> PolicyError {
        PolicyError::Input { kind: self.kind.clone(), input: input.into(), message }
    }
}

/// Every actor of an export, with its manifest.
#[derive(Debug)]
pub struct OnnxPolicy {
    dir: PathBuf,
    manifest: Manifest,
    actors: BTreeMap<String, Actor>,
}

impl OnnxPolicy {
    /// Loads `dir/manifest.json` and every actor it lists.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, PolicyError> {
        let dir = dir.as_ref().to_path_buf();
        let manifest = Manifest::read(&dir.join("manifest.json"))?;
        let actors = manifest
            .kinds
            .iter()
            .map(|(kind, entry)| Ok((kind.clone(), Actor::load(&dir, kind, entry)?)))
            .collect::<Result<_, PolicyError>>()?;
        Ok(Self { dir, manifest, actors })
    }

    /// The export's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The actor of `kind`, if the export has one.
    pub fn actor(&self, kind: &str) -> Option<&Actor> {
        self.actors.get(kind)
    }

    /// Kinds with an actor.
    pub fn kinds(&self) -> impl Iterator<Item = &str> {
        self.actors.keys().map(String::as_str)
    }

    /// Errors with one line naming the first difference when the actors cannot read the
    /// observations of scenario `scenario` (see [`Manifest::mismatch`]).
    pub fn check(
        &self,
        scenario: &str,
        layout_version: &str,
        categories: &[String],
        layouts: &BTreeMap<String, KindLayout>,
    ) -> Result<(), PolicyError> {
        match self.manifest.mismatch(layout_version, categories, layouts) {
            None => Ok(()),
            Some(mismatch) => Err(PolicyError::Mismatch { dir: self.dir.clone(), scenario: scenario.into(), mismatch }),
        }
    }
}

#[cfg(test)]
mod tests;

/// Recorded observations of an export with the reference actions (`samples.safetensors`:
/// `<kind>/<input>` and `<kind>/action_torch`, `<kind>/action_onnxruntime`), for parity
/// checks of a runtime.
pub mod samples {
    use super::*;
    use safetensors::{Dtype, SafeTensors};

    /// One kind's recorded rows.
    #[derive(Clone, Debug, Default)]
    pub struct KindSamples {
        /// Rows (robots) recorded.
        pub rows: usize,
        /// Inputs by name: dtype-tagged flat values.
        pub inputs: BTreeMap<String, Values>,
        /// Reference actions by runtime (`torch`, `onnxruntime`), flat `(rows, act_dim)`.
        pub actions: BTreeMap<String, Vec<f32>>,
    }

    /// Flat values of one recorded tensor.
    #[derive(Clone, Debug)]
    pub enum Values {
        U8(Vec<u8>),
        F32(Vec<f32>),
        Bool(Vec<bool>),
    }

    impl Values {
        /// A borrowed [`Input`].
        pub fn input(&self) -> Input<'_> {
            match self {
                Values::U8(x) => Input::U8(x),
                Values::F32(x) => Input::F32(x),
                Values::Bool(x) => Input::Bool(x),
            }
        }
    }

    /// Reads the samples file of an export, by kind.
    pub fn read(path: &Path) -> Result<BTreeMap<String, KindSamples>, PolicyError> {
        let bytes = std::fs::read(path).map_err(|source| PolicyError::Io { path: path.into(), source })?;
        let bad = |message: String| PolicyError::Manifest { path: path.into(), message };
        let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let mut out: BTreeMap<String, KindSamples> = BTreeMap::new();
        for (name, view) in st.tensors() {
            let (kind, key) = name.split_once('/').ok_or_else(|| bad(format!("tensor {name:?} is not <kind>/<name>")))?;
            let entry = out.entry(kind.to_string()).or_default();
            let rows = *view.shape().first().ok_or_else(|| bad(format!("tensor {name:?} has no batch axis")))?;
            if entry.rows != 0 && entry.rows != rows {
                return Err(bad(format!("tensor {name:?} has {rows} rows, other tensors of {kind} {}", entry.rows)));
            }
            entry.rows = rows;
            let data = view.data();
            let values = match view.dtype() {
                Dtype::U8 => Values::U8(data.to_vec()),
                Dtype::BOOL => Values::Bool(data.iter().map(|&b| b != 0).collect()),
                Dtype::F32 => Values::F32(data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
                other => return Err(bad(format!("tensor {name:?} has dtype {other:?}"))),
            };
            match (key.strip_prefix("action_"), values) {
                (Some(runtime), Values::F32(v)) => {
                    entry.actions.insert(runtime.to_string(), v);
                }
                (Some(_), _) => return Err(bad(format!("tensor {name:?}: actions are float32"))),
                (None, v) => {
                    entry.inputs.insert(key.to_string(), v);
                }
            }
        }
        Ok(out)
    }

    /// Largest |tract − reference| action difference over every kind's recorded rows, by
    /// kind and by reference runtime (every `<kind>/action_<runtime>` of the samples:
    /// `torch`, `onnxruntime`); tract runs once per kind.
    pub fn max_abs_diff(policy: &OnnxPolicy) -> Result<BTreeMap<String, BTreeMap<String, f32>>, PolicyError> {
        let name = policy.manifest().samples.clone().unwrap_or_else(|| "samples.safetensors".into());
        let path = policy.dir().join(name);
        let recorded = read(&path)?;
        let mut out = BTreeMap::new();
        for kind in policy.kinds() {
            let actor = policy.actor(kind).expect("listed kind");
            let bad = |message: String| PolicyError::Manifest { path: path.clone(), message };
            let rec = recorded.get(kind).ok_or_else(|| bad(format!("no samples of kind {kind}")))?;
            let inputs = actor
                .inputs()
                .iter()
                .map(|s| rec.inputs.get(&s.name).map(Values::input).ok_or_else(|| bad(format!("no {kind}/{} samples", s.name))))
                .collect::<Result<Vec<_>, _>>()?;
            if rec.actions.is_empty() {
                return Err(bad(format!("no {kind}/action_<runtime> samples")));
            }
            let got = actor.act(rec.rows, &inputs)?;
            let mut worst = BTreeMap::new();
            for (reference, want) in &rec.actions {
                if got.len() != want.len() {
                    return Err(bad(format!("{kind}: {} {reference} actions for {} computed", want.len(), got.len())));
                }
                let d = got.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                worst.insert(reference.clone(), d);
            }
            out.insert(kind.to_string(), worst);
        }
        Ok(out)
    }
}
