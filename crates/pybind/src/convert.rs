//! The `Scenario` class and conversions between Python values, TOML values and errors.

use corral_sim::{ScenarioConfig, SimError};
use pyo3::exceptions::{PyMemoryError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

pyo3::create_exception!(
    _core,
    ScenarioError,
    PyValueError,
    "A scenario that cannot be used; `file`, `key` and `reason` say why."
);

/// A Python exception for a scenario error, with `file`, `key` and `reason` attributes.
pub fn scenario_err(py: Python<'_>, e: &corral_sim::ScenarioError) -> PyErr {
    let err = ScenarioError::new_err(e.to_string());
    let value = err.value(py);
    let _ = value.setattr("file", e.file.clone());
    let _ = value.setattr("key", e.key.clone());
    let _ = value.setattr("reason", e.reason.clone());
    err
}

/// Maps a simulator error to the Python exception a user expects.
pub fn sim_err(py: Python<'_>, e: SimError) -> PyErr {
    match e {
        SimError::Scenario(s) => scenario_err(py, &s),
        SimError::ActionShape { .. }
        | SimError::NonFiniteAction { .. }
        | SimError::MaskLength { .. }
        | SimError::Layout(_)
        | SimError::Invalid(_) => PyValueError::new_err(e.to_string()),
        SimError::Placement { .. } => PyRuntimeError::new_err(e.to_string()),
        SimError::TooLarge { .. } => PyMemoryError::new_err(e.to_string()),
    }
}

/// Converts a Python value (bool, int, float, str, list/tuple, dict) into a TOML value.
pub fn to_toml(key: &str, v: &Bound<'_, PyAny>) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract()?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items: Vec<Bound<'_, PyAny>> = v.try_iter()?.collect::<PyResult<_>>()?;
        return Ok(toml::Value::Array(items.iter().map(|i| to_toml(key, i)).collect::<PyResult<_>>()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, val) in d.iter() {
            let k: String = k.extract()?;
            let value = to_toml(&format!("{key}.{k}"), &val)?;
            t.insert(k, value);
        }
        return Ok(toml::Value::Table(t));
    }
    Err(PyTypeError::new_err(format!(
        "override `{key}`: cannot use a value of type {} in a scenario (bool, int, float, str, list or dict)",
        v.get_type().name()?
    )))
}

fn overrides(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<(String, toml::Value)>> {
    let mut out = Vec::new();
    if let Some(d) = kwargs {
        for (k, v) in d.iter() {
            let key: String = k.extract()?;
            let value = to_toml(&key, &v)?;
            out.push((key, value));
        }
    }
    Ok(out)
}

/// A validated scenario (the one config type, defined in Rust).
#[pyclass(module = "corral._core", name = "Scenario", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyScenario {
    pub cfg: ScenarioConfig,
    /// Where it came from (file path, `<string>` or `<override>`).
    pub source: String,
}

#[pymethods]
impl PyScenario {
    /// Loads a scenario file, then applies dotted-key overrides (`**{"arena.obstacles.count": 5}`).
    #[staticmethod]
    #[pyo3(signature = (path, **overrides_))]
    fn from_file(py: Python<'_>, path: std::path::PathBuf, overrides_: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let o = overrides(overrides_)?;
        let cfg = ScenarioConfig::from_file_with_overrides(&path, &o).map_err(|e| scenario_err(py, &e))?;
        Ok(Self { cfg, source: path.display().to_string() })
    }

    /// Parses scenario TOML text; `source` names it in errors.
    #[staticmethod]
    #[pyo3(signature = (text, source = "<string>".to_string(), **overrides_))]
    fn from_toml(py: Python<'_>, text: &str, source: String, overrides_: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let o = overrides(overrides_)?;
        let cfg = ScenarioConfig::from_toml_str(text, &source, &o).map_err(|e| scenario_err(py, &e))?;
        Ok(Self { cfg, source })
    }

    /// A copy with dotted-key overrides applied and validated.
    #[pyo3(signature = (**overrides_))]
    fn replace(&self, py: Python<'_>, overrides_: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let o = overrides(overrides_)?;
        let cfg = self.cfg.with_overrides(&o, "<override>").map_err(|e| scenario_err(py, &e))?;
        Ok(Self { cfg, source: self.source.clone() })
    }

    /// The full scenario (every field) as TOML text.
    fn to_toml(&self) -> String {
        self.cfg.to_toml_string()
    }

    /// The full scenario as JSON text (`to_dict` parses it).
    fn to_json(&self) -> String {
        let table = self.cfg.to_table();
        serde_json::to_string(&table).unwrap_or_default()
    }

    /// The full scenario as a dict (every field).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?.call_method1("loads", (self.to_json(),))
    }

    /// The observation/action spec as a dict.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?.call_method1("loads", (self.spec_json(),))
    }

    /// The observation/action spec as JSON text.
    fn spec_json(&self) -> String {
        corral_sim::ObsSpec::new(&self.cfg).to_json()
    }

    /// Versioned scenario id.
    #[getter]
    fn id(&self) -> String {
        self.cfg.id.clone()
    }

    /// Where the scenario came from.
    #[getter]
    fn source(&self) -> String {
        self.source.clone()
    }

    /// Robots per kind, `{"catcher": 3, ...}`.
    #[getter]
    fn counts(&self) -> Vec<(&'static str, usize)> {
        corral_sim::RobotKind::ALL.iter().map(|&k| (k.name(), self.cfg.robots.count(k))).collect()
    }

    fn __repr__(&self) -> String {
        format!("Scenario(id={:?}, source={:?})", self.cfg.id, self.source)
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.cfg == other.cfg
    }
}
