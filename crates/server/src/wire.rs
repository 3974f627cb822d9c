//! The wire format: step outputs and action batches as safetensors buffers with a small header.
//!
//! Every tensor is little-endian and C-ordered. Outputs are named `<kind>/<field>` (e.g.
//! `observer/grid`, `catcher/reward`) plus the batch-level `team_reward`, `terminated`,
//! `truncated`, `episode_step`, `reset`, `episode_done`, `metrics`, `global_state`. The
//! header (`__metadata__`) carries `version`, `server`, `step` (batched steps since start)
//! and `envs`. Action batches are tensors named after the kinds, `F32 (envs, robots, act_dim)`.

use std::collections::HashMap;

use corral_sim::output::StepOutput;
use corral_sim::{RobotKind, ScenarioConfig};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// A request that cannot be served; the text goes back to the client.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct WireError(pub String);

fn bytes_of<T: Copy>(s: &[T]) -> &[u8] {
    // SAFETY: only instantiated with plain-old-data (f32, u32, u8, bool), whose bytes are
    // all initialised; the slice covers exactly the same memory.
    unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<u8>(), std::mem::size_of_val(s)) }
}

fn push<'a>(
    views: &mut Vec<(String, TensorView<'a>)>,
    name: String,
    dtype: Dtype,
    shape: Vec<usize>,
    data: &'a [u8],
) -> Result<(), WireError> {
    let v = TensorView::new(dtype, shape, data).map_err(|e| WireError(format!("encoding {name}: {e}")))?;
    views.push((name, v));
    Ok(())
}

/// Serialises every buffer of `out` with the header fields.
pub fn encode_output(out: &StepOutput, server: &str, step: u64) -> Result<Vec<u8>, WireError> {
    let e = out.envs;
    let mut views: Vec<(String, TensorView<'_>)> = Vec::with_capacity(48);
    let mut push = |name: String, dtype: Dtype, shape: Vec<usize>, data| push(&mut views, name, dtype, shape, data);
    for k in &out.kinds {
        let (n, g, name) = (k.robots, k.grid_size, k.kind.name());
        push(format!("{name}/state"), Dtype::F32, vec![e, n, corral_sim::STATE_DIM], bytes_of(&k.state))?;
        push(format!("{name}/reward"), Dtype::F32, vec![e, n], bytes_of(&k.reward))?;
        push(format!("{name}/reward_terms"), Dtype::F32, vec![e, n, corral_sim::RewardTerm::COUNT], bytes_of(&k.reward_terms))?;
        push(format!("{name}/alive"), Dtype::BOOL, vec![e, n], bytes_of(&k.alive))?;
        push(format!("{name}/grid"), Dtype::U8, vec![e, n, g, g], &k.grid)?;
        push(format!("{name}/vec"), Dtype::F32, vec![e, n, corral_sim::obs::VEC_DIM], bytes_of(&k.vec))?;
        push(format!("{name}/runners"), Dtype::F32, vec![e, n, k.runner_cap, corral_sim::obs::RUNNER_DIM], bytes_of(&k.runners))?;
        push(format!("{name}/runners_mask"), Dtype::BOOL, vec![e, n, k.runner_cap], bytes_of(&k.runners_mask))?;
        push(format!("{name}/team"), Dtype::F32, vec![e, n, k.team_cap, corral_sim::obs::TEAM_DIM], bytes_of(&k.team))?;
        push(format!("{name}/team_mask"), Dtype::BOOL, vec![e, n, k.team_cap], bytes_of(&k.team_mask))?;
    }
    push("team_reward".into(), Dtype::F32, vec![e, 2], bytes_of(&out.team_reward))?;
    push("terminated".into(), Dtype::BOOL, vec![e], bytes_of(&out.terminated))?;
    push("truncated".into(), Dtype::BOOL, vec![e], bytes_of(&out.truncated))?;
    push("episode_step".into(), Dtype::U32, vec![e], bytes_of(&out.episode_step))?;
    push("reset".into(), Dtype::BOOL, vec![e], bytes_of(&out.reset))?;
    push("episode_done".into(), Dtype::BOOL, vec![e], bytes_of(&out.episode_done))?;
    push("metrics".into(), Dtype::F32, vec![e, corral_sim::Metric::COUNT], bytes_of(&out.metrics))?;
    push("global_state".into(), Dtype::F32, vec![e, out.state_dim], bytes_of(&out.global_state))?;
    let header = HashMap::from([
        ("version".to_string(), corral_sim::obs::LAYOUT_VERSION.to_string()),
        ("server".to_string(), server.to_string()),
        ("step".to_string(), step.to_string()),
        ("envs".to_string(), e.to_string()),
    ]);
    safetensors::serialize(views, Some(header)).map_err(|e| WireError(format!("encoding the step output: {e}")))
}

/// Decoded action batch: per kind `(envs, robots, act_dim)` flattened, in kind order.
pub type Actions = [Vec<f32>; RobotKind::COUNT];

/// Parses an action batch for `envs` arenas of `cfg`, checking names, dtypes and shapes.
pub fn decode_actions(payload: &[u8], cfg: &ScenarioConfig, envs: usize) -> Result<Actions, WireError> {
    let st = SafeTensors::deserialize(payload)
        .map_err(|e| WireError(format!("invalid safetensors payload ({} bytes): {e}", payload.len())))?;
    for name in st.names() {
        if RobotKind::ALL.iter().all(|k| k.name() != name) {
            return Err(WireError(format!(
                "unknown tensor `{name}` in the action batch; expected kinds {:?}",
                RobotKind::ALL.iter().filter(|k| cfg.robots.count(**k) > 0).map(|k| k.name()).collect::<Vec<_>>()
            )));
        }
    }
    let mut out: Actions = Default::default();
    for kind in RobotKind::ALL {
        let want = vec![envs, cfg.robots.count(kind), kind.act_dim()];
        let t = match st.tensor(kind.name()) {
            Ok(t) => t,
            Err(_) if want[1] == 0 => continue,
            Err(_) => {
                return Err(WireError(format!("actions[{:?}] missing: expected F32 of shape {want:?}", kind.name())))
            }
        };
        if t.dtype() != Dtype::F32 {
            return Err(WireError(format!("actions[{:?}]: expected dtype F32, got {:?}", kind.name(), t.dtype())));
        }
        if t.shape() != want.as_slice() {
            return Err(WireError(format!(
                "actions[{:?}]: expected shape {want:?} (envs, robots, act_dim), got {:?}",
                kind.name(),
                t.shape()
            )));
        }
        out[kind as usize] = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    }
    Ok(out)
}

/// Encodes an action batch (used by clients and tests).
pub fn encode_actions(actions: &[(RobotKind, Vec<usize>, Vec<f32>)]) -> Result<Vec<u8>, WireError> {
    let views = actions
        .iter()
        .map(|(k, shape, data)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes_of(data))
                .map(|v| (k.name().to_string(), v))
                .map_err(|e| WireError(format!("encoding actions[{:?}]: {e}", k.name())))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, None).map_err(|e| WireError(format!("encoding actions: {e}")))
}
