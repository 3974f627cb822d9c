//! The `VecArena` class: batched stepping with the GIL released and zero-copy numpy views.
//!
//! The output buffers live inside the Rust `VecArena` and are allocated once. `buffers()`
//! hands out numpy arrays that *view* them (read-only, base = this object), so they stay
//! valid for the object's lifetime and are overwritten in place by every `reset`/`step`.

use corral_sim::bench::BenchConfig;
use corral_sim::output::{Field, FieldData, StepOutput};
use corral_sim::{AutoReset, RobotKind, VecArena, VecArenaOptions};
use numpy::ndarray::{ArrayViewD, IxDyn};
use numpy::{Element, PyArray, PyArrayMethods, PyReadonlyArray1, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use corral_record::{EpisodeRecorder, GridSelection, LiveOptions, RecordError, RecordSummary, RecorderOptions};

use crate::convert::{sim_err, PyScenario};

/// `envs` arenas of one scenario, stepped in parallel in Rust.
#[pyclass(module = "corral._core", name = "VecArena")]
pub struct PyVecArena {
    inner: VecArena,
    closed: bool,
    views: Option<Py<PyDict>>,
    /// Recordings and live views attached to an env, by id; each records after every
    /// `reset`/`step`.
    recorders: Vec<(u64, usize, EpisodeRecorder)>,
    next_recorder: u64,
}

fn record_err(e: RecordError) -> PyErr {
    match e {
        RecordError::Io { .. } => pyo3::exceptions::PyOSError::new_err(e.to_string()),
        RecordError::Mismatch(_) => PyValueError::new_err(e.to_string()),
        _ => PyRuntimeError::new_err(e.to_string()),
    }
}

fn summary_dict<'py>(py: Python<'py>, s: &RecordSummary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("path", s.path.as_ref().map(|p| p.display().to_string()))?;
    d.set_item("messages", s.messages)?;
    d.set_item("frames", s.frames)?;
    d.set_item("episodes", s.episodes)?;
    d.set_item("bytes", s.bytes)?;
    d.set_item("dropped", s.dropped)?;
    Ok(d)
}

impl PyVecArena {
    /// Records every attached recorder; a failing one is detached and its error raised.
    fn record_attached(&mut self, py: Python<'_>) -> PyResult<()> {
        if self.recorders.is_empty() {
            return Ok(());
        }
        let (inner, recorders) = (&self.inner, &mut self.recorders);
        // One GIL release for all of them (each only copies its env's state).
        let failed = py.detach(|| {
            recorders.iter_mut().enumerate().find_map(|(i, (_, env, rec))| rec.record_env(inner, *env).err().map(|e| (i, e)))
        });
        match failed {
            Some((i, e)) => {
                self.recorders.remove(i);
                Err(record_err(e))
            }
            None => Ok(()),
        }
    }
}

/// A read-only numpy view of `data` shaped `shape`, kept alive by `owner`.
fn view<'py, T: Element>(owner: &Bound<'py, PyAny>, data: &[T], shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    debug_assert_eq!(shape.iter().product::<usize>(), data.len());
    // SAFETY: `data` is a buffer of the `VecArena` owned by `owner`; it is allocated once and
    // never reallocated, and `owner` (the array's base) outlives the array.
    let array = unsafe {
        let v = ArrayViewD::from_shape_ptr(IxDyn(shape), data.as_ptr());
        PyArray::borrow_from_array(&v, owner.clone())
    };
    let array = array.into_any();
    array.getattr("flags")?.setattr("writeable", false)?;
    Ok(array)
}

/// A read-only numpy view of one output field, shaped `(envs, *shape)`.
fn field_view<'py>(owner: &Bound<'py, PyAny>, f: &Field<'_>, envs: usize) -> PyResult<Bound<'py, PyAny>> {
    let shape = f.batched_shape(envs);
    match f.data {
        FieldData::F32(d) => view(owner, d, &shape),
        FieldData::U32(d) => view(owner, d, &shape),
        FieldData::U8(d) => view(owner, d, &shape),
        FieldData::Bool(d) => view(owner, d, &shape),
    }
}

#[pymethods]
impl PyVecArena {
    /// `num_envs` arenas of `scenario` reset with `seed`, stepped on `threads` workers
    /// (default one per core); `autoreset` is `"next_step"` or `"disabled"`.
    #[new]
    #[pyo3(signature = (scenario, num_envs, seed = 0, threads = None, autoreset = "next_step", observations = true, first_env = 0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        scenario: &PyScenario,
        num_envs: usize,
        seed: u64,
        threads: Option<usize>,
        autoreset: &str,
        observations: bool,
        first_env: u64,
    ) -> PyResult<Self> {
        let autoreset = match autoreset {
            "next_step" => AutoReset::NextStep,
            "disabled" => AutoReset::Disabled,
            other => {
                return Err(PyValueError::new_err(format!(
                    "autoreset must be \"next_step\" or \"disabled\", got {other:?}"
                )))
            }
        };
        let opts = VecArenaOptions { threads, autoreset, skip_observations: !observations, first_env };
        let cfg = scenario.cfg.clone();
        let inner = py.detach(|| VecArena::new(cfg, num_envs, seed, opts)).map_err(|e| sim_err(py, e))?;
        Ok(Self { inner, closed: false, views: None, recorders: Vec::new(), next_recorder: 0 })
    }

    /// Zero-copy read-only numpy views of every output buffer (created once, then cached),
    /// named like the wire format: `<kind>/<field>` (`catcher/grid`, …) and the per-env
    /// `team_reward`, `terminated`, `truncated`, `episode_step`, `reset`, `episode_done`,
    /// `metrics`, `global_state` (the field table of `corral_sim::fields`).
    fn buffers<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        let py = slf.py();
        if let Some(v) = &slf.borrow().views {
            return Ok(v.bind(py).clone());
        }
        let owner = slf.as_any();
        let d = PyDict::new(py);
        {
            let this = slf.borrow();
            let out = this.inner.output();
            for f in out.fields() {
                d.set_item(f.key(), field_view(owner, &f, out.envs)?)?;
            }
        }
        slf.borrow_mut().views = Some(d.clone().unbind());
        Ok(d)
    }

    /// Resets the envs selected by `mask` (`bool (envs,)`, all when `None`); a `seed`
    /// replaces the base seed. Releases the GIL while resetting.
    #[pyo3(signature = (seed = None, mask = None))]
    fn reset(&mut self, py: Python<'_>, seed: Option<u64>, mask: Option<PyReadonlyArray1<'_, bool>>) -> PyResult<()> {
        self.check_open()?;
        let mask = match &mask {
            Some(m) => Some(m.as_slice().map_err(|_| PyValueError::new_err("reset mask must be a contiguous bool array"))?),
            None => None,
        };
        let inner = &mut self.inner;
        py.detach(|| inner.reset(seed, mask).map(|_| ())).map_err(|e| sim_err(py, e))?;
        self.record_attached(py)
    }

    /// Steps every env with `float32 (envs, robots, act_dim)` C-contiguous actions per kind
    /// (`None` for a kind with no robots). Releases the GIL while stepping.
    #[pyo3(signature = (catcher = None, observer = None, communication = None, runner = None))]
    fn step(
        &mut self,
        py: Python<'_>,
        catcher: Option<PyReadonlyArrayDyn<'_, f32>>,
        observer: Option<PyReadonlyArrayDyn<'_, f32>>,
        communication: Option<PyReadonlyArrayDyn<'_, f32>>,
        runner: Option<PyReadonlyArrayDyn<'_, f32>>,
    ) -> PyResult<()> {
        self.check_open()?;
        let envs = self.inner.num_envs();
        let cfg = self.inner.config().clone();
        let arrays = [catcher, observer, communication, runner];
        let mut slices: [&[f32]; RobotKind::COUNT] = [&[]; RobotKind::COUNT];
        for kind in RobotKind::ALL {
            let n = cfg.robots.count(kind);
            let want = [envs, n, kind.act_dim()];
            match &arrays[kind as usize] {
                Some(a) => {
                    if a.shape() != want {
                        return Err(PyValueError::new_err(format!(
                            "actions[{:?}]: expected shape {:?} (envs, robots, act_dim), got {:?}",
                            kind.name(),
                            want,
                            a.shape()
                        )));
                    }
                    slices[kind as usize] = a.as_slice().map_err(|_| {
                        PyValueError::new_err(format!("actions[{:?}] must be C-contiguous", kind.name()))
                    })?;
                }
                None if n > 0 => {
                    return Err(PyValueError::new_err(format!(
                        "actions[{:?}] missing: expected float32 of shape {:?}",
                        kind.name(),
                        want
                    )))
                }
                None => {}
            }
        }
        let inner = &mut self.inner;
        py.detach(|| inner.step(slices).map(|_| ())).map_err(|e| sim_err(py, e))?;
        self.record_attached(py)
    }

    /// Attaches a recorder of env `env`: to the MCAP file `path`, or, with `live` set to
    /// `"HOST:PORT"`, a Foxglove WebSocket server there (paced to `speed` simulated seconds
    /// per second, 0 unpaced). It records the current output now and after every
    /// `reset`/`step` until `stop_recording`. `grids` is `"all"`, `"first"` or `"none"`.
    /// Returns `(id, port)` (`port` of the live view, else `None`).
    #[pyo3(signature = (env, path = None, live = None, grids = "all", speed = 1.0))]
    fn start_recording(
        &mut self,
        py: Python<'_>,
        env: usize,
        path: Option<std::path::PathBuf>,
        live: Option<&str>,
        grids: &str,
        speed: f64,
    ) -> PyResult<(u64, Option<u16>)> {
        self.check_open()?;
        if env >= self.inner.num_envs() {
            return Err(PyValueError::new_err(format!("env {env} out of range for {} envs", self.inner.num_envs())));
        }
        let grids: GridSelection = grids.parse().map_err(record_err)?;
        let options = RecorderOptions { grids, ..Default::default() };
        let cfg = self.inner.config();
        let mut rec = match (path, live) {
            (Some(path), None) => EpisodeRecorder::create(path, cfg, options),
            (None, Some(addr)) => {
                let addr = addr.parse().map_err(|e| PyValueError::new_err(format!("live address {addr:?}: {e} (want HOST:PORT)")))?;
                py.detach(|| EpisodeRecorder::live(cfg, options, LiveOptions { addr, speed }))
            }
            _ => return Err(PyValueError::new_err("give exactly one of path (an MCAP file) and live (HOST:PORT)")),
        }
        .map_err(record_err)?;
        rec.record_env(&self.inner, env).map_err(record_err)?;
        let id = self.next_recorder;
        self.next_recorder += 1;
        let port = rec.port();
        self.recorders.push((id, env, rec));
        Ok((id, port))
    }

    /// Detaches recorder `id`, finishes its file (or stops its server) and returns what it
    /// wrote: `{"path", "messages", "frames", "episodes", "bytes", "dropped"}`.
    fn stop_recording<'py>(&mut self, py: Python<'py>, id: u64) -> PyResult<Bound<'py, PyDict>> {
        let i = self
            .recorders
            .iter()
            .position(|(r, ..)| *r == id)
            .ok_or_else(|| PyValueError::new_err(format!("no recording {id} is attached (already stopped?)")))?;
        let (_, _, rec) = self.recorders.remove(i);
        let summary = py.detach(|| rec.finish()).map_err(record_err)?;
        summary_dict(py, &summary)
    }

    /// The observation/action spec as JSON text.
    fn spec_json(&self) -> String {
        self.inner.spec().to_json()
    }

    /// Static obstacles of env `env`'s episode as dicts: `{"shape": "box", "center",
    /// "half_extents", "angle"}` or `{"shape": "disc", "center", "radius"}` (m, rad).
    fn obstacles<'py>(&self, py: Python<'py>, env: usize) -> PyResult<Vec<Bound<'py, PyDict>>> {
        if env >= self.inner.num_envs() {
            return Err(PyValueError::new_err(format!("env {env} out of range for {} envs", self.inner.num_envs())));
        }
        self.inner
            .arena(env)
            .obstacles()
            .iter()
            .map(|o| {
                let d = PyDict::new(py);
                match *o {
                    corral_sim::geometry::Obstacle::Box { center, half, angle } => {
                        d.set_item("shape", "box")?;
                        d.set_item("center", center.to_vec())?;
                        d.set_item("half_extents", half.to_vec())?;
                        d.set_item("angle", angle)?;
                    }
                    corral_sim::geometry::Obstacle::Disc { center, radius } => {
                        d.set_item("shape", "disc")?;
                        d.set_item("center", center.to_vec())?;
                        d.set_item("radius", radius)?;
                    }
                }
                Ok(d)
            })
            .collect()
    }

    /// Marks the arena closed: later `reset`/`step` calls raise. The buffers stay readable
    /// (numpy views keep them alive) and are freed with the object.
    fn close(&mut self, py: Python<'_>) {
        self.closed = true;
        // Attached recordings are finished (their files stay readable); errors go to stderr.
        let recorders = std::mem::take(&mut self.recorders);
        py.detach(|| drop(recorders));
    }

    /// Whether `close()` was called.
    #[getter]
    fn closed(&self) -> bool {
        self.closed
    }

    /// Number of envs.
    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }

    /// Worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    /// The base seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.seed()
    }

    /// The scenario.
    #[getter]
    fn scenario(&self) -> PyScenario {
        PyScenario { cfg: (**self.inner.config()).clone(), source: "<VecArena>".into() }
    }
}

impl PyVecArena {
    fn check_open(&self) -> PyResult<()> {
        if self.closed {
            Err(PyRuntimeError::new_err("this VecArena is closed"))
        } else {
            Ok(())
        }
    }
}

/// Times the Rust-only step loop (seeded random actions, GIL released); returns JSON text.
#[pyfunction]
#[pyo3(signature = (scenario, envs = 64, steps = 1000, warmup = 50, threads = None, seed = 0, observations = true))]
pub fn bench(
    py: Python<'_>,
    scenario: &PyScenario,
    envs: usize,
    steps: usize,
    warmup: usize,
    threads: Option<usize>,
    seed: u64,
    observations: bool,
) -> PyResult<String> {
    let cfg = scenario.cfg.clone();
    let run = BenchConfig { envs, steps, warmup, threads, seed, observations };
    let report = py.detach(|| corral_sim::bench::run(&cfg, &run)).map_err(|e| sim_err(py, e))?;
    serde_json::to_string(&report).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// Copies of every buffer of `out` as fresh numpy arrays (named like `buffers()`).
fn snapshot<'py>(py: Python<'py>, out: &StepOutput) -> PyResult<Bound<'py, PyDict>> {
    fn arr<'py, T: Element + Copy>(py: Python<'py>, data: &[T], shape: Vec<usize>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyArray::from_slice(py, data).reshape(shape)?.into_any())
    }
    let d = PyDict::new(py);
    for f in out.fields() {
        let shape = f.batched_shape(out.envs);
        let a = match f.data {
            FieldData::F32(x) => arr(py, x, shape)?,
            FieldData::U32(x) => arr(py, x, shape)?,
            FieldData::U8(x) => arr(py, x, shape)?,
            FieldData::Bool(x) => arr(py, x, shape)?,
        };
        d.set_item(f.key(), a)?;
    }
    Ok(d)
}

/// Runs `actions` (a list of per-step `{kind: float32 (envs, robots, act_dim)}`) through a
/// Rust-owned `VecArena` and returns a copy of every output after the reset and after each
/// step: the reference the Python-side parity tests compare `VecEnv` against.
#[pyfunction]
#[pyo3(signature = (scenario, num_envs, seed, actions, threads = None))]
pub fn rust_rollout<'py>(
    py: Python<'py>,
    scenario: &PyScenario,
    num_envs: usize,
    seed: u64,
    actions: Vec<Bound<'py, PyDict>>,
    threads: Option<usize>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let opts = VecArenaOptions { threads, ..Default::default() };
    let mut v = VecArena::new(scenario.cfg.clone(), num_envs, seed, opts).map_err(|e| sim_err(py, e))?;
    let mut out = vec![snapshot(py, v.output())?];
    for step in &actions {
        let mut owned: [Vec<f32>; RobotKind::COUNT] = Default::default();
        for kind in RobotKind::ALL {
            if let Some(a) = step.get_item(kind.name())? {
                let a: PyReadonlyArrayDyn<'_, f32> = a.extract()?;
                owned[kind as usize] = a.as_array().iter().copied().collect();
            }
        }
        v.step([&owned[0], &owned[1], &owned[2], &owned[3]]).map_err(|e| sim_err(py, e))?;
        out.push(snapshot(py, v.output())?);
    }
    Ok(out)
}
