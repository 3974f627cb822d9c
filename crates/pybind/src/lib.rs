//! `corral._core`: the pyo3 module over the Rust simulator (scenarios, batched arenas, bench).

mod convert;
mod vec_arena;

use pyo3::prelude::*;

pub use convert::ScenarioError;

/// The Rust core of Corral.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("LAYOUT_VERSION", corral_sim::obs::LAYOUT_VERSION)?;
    m.add("ScenarioError", m.py().get_type::<ScenarioError>())?;
    m.add_class::<convert::PyScenario>()?;
    m.add_class::<vec_arena::PyVecArena>()?;
    m.add_function(wrap_pyfunction!(categories, m)?)?;
    m.add_function(wrap_pyfunction!(vec_arena::bench, m)?)?;
    m.add_function(wrap_pyfunction!(vec_arena::rust_rollout, m)?)?;
    Ok(())
}

/// Grid categories in bit order (bit i of a grid cell is `categories()[i]`).
#[pyfunction]
fn categories() -> Vec<&'static str> {
    corral_sim::obs::ObsSpec::categories_in_bit_order()
}
