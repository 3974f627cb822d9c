//! The wire format: step outputs and action batches as safetensors buffers with a small header.
//!
//! Every tensor is little-endian and C-ordered. Outputs are named `<kind>/<field>` (e.g.
//! `observer/grid`, `catcher/reward`) plus the batch-level `team_reward`, `terminated`,
//! `truncated`, `episode_step`, `reset`, `episode_done`, `metrics`, `global_state`. The
//! header (`__metadata__`) carries `version`, `server`, `step` (batched steps since start)
//! and `envs`. Action batches are tensors named after the kinds, `F32 (envs, robots, act_dim)`.
//!
//! Outputs are written straight into a caller's buffer ([`encode_output_into`]), so the server
//! can place them in zenoh shared memory; the tensors are laid out as `safetensors::serialize`
//! would (by descending dtype alignment, then name), so every tensor is aligned to its dtype.

use std::collections::BTreeMap;

use corral_sim::output::StepOutput;
use corral_sim::{RobotKind, ScenarioConfig};
use safetensors::tensor::{Dtype, SafeTensors, TensorInfo, TensorView};
use serde::ser::{SerializeMap, Serializer};

/// A request that cannot be served; the text goes back to the client.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct WireError(pub String);

/// One output tensor: name, dtype, shape and its bytes in the step output.
struct Field<'a> {
    name: String,
    dtype: Dtype,
    shape: Vec<usize>,
    data: &'a [u8],
}

/// The safetensors dtype of an output field's element type.
fn dtype(d: corral_sim::output::Dtype) -> Dtype {
    use corral_sim::output::Dtype as D;
    match d {
        D::F32 => Dtype::F32,
        D::U32 => Dtype::U32,
        D::U8 => Dtype::U8,
        D::Bool => Dtype::BOOL,
    }
}

/// Every buffer of `out` (the field table of `corral_sim::fields`), in wire order
/// (descending dtype alignment, then name).
fn fields(out: &StepOutput) -> Vec<Field<'_>> {
    let mut v: Vec<Field<'_>> = out
        .fields()
        .into_iter()
        .map(|f| Field { name: f.key(), dtype: dtype(f.data.dtype()), shape: f.batched_shape(out.envs), data: f.data.bytes() })
        .collect();
    // NOTE: the same order as `safetensors::serialize`, which keeps every tensor aligned.
    v.sort_by(|a, b| b.dtype.cmp(&a.dtype).then_with(|| a.name.cmp(&b.name)));
    v
}

/// The safetensors tensor table of `fields` (name to dtype, shape and data offsets, in
/// order) and the data length in bytes.
fn table<'f>(fields: &'f [Field<'_>]) -> (Vec<(&'f str, TensorInfo)>, usize) {
    let mut offset = 0;
    let table = fields
        .iter()
        .map(|f| {
            let info = TensorInfo { dtype: f.dtype, shape: f.shape.clone(), data_offsets: (offset, offset + f.data.len()) };
            offset += f.data.len();
            (f.name.as_str(), info)
        })
        .collect();
    (table, offset)
}

/// The safetensors header (8-byte length, then JSON padded to 8 bytes) of `fields`.
fn header(fields: &[Field<'_>], meta: &BTreeMap<&str, String>) -> Result<Vec<u8>, WireError> {
    let err = |e: serde_json::Error| WireError(format!("encoding the step output header: {e}"));
    let mut json = Vec::with_capacity(64 * fields.len());
    let mut ser = serde_json::Serializer::new(&mut json);
    let mut map = ser.serialize_map(Some(fields.len() + 1)).map_err(err)?;
    map.serialize_entry("__metadata__", meta).map_err(err)?;
    for (name, info) in table(fields).0 {
        map.serialize_entry(name, &info).map_err(err)?;
    }
    map.end().map_err(err)?;
    json.resize(json.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + json.len());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    Ok(out)
}

/// Copies the data of `fields` back to back into `dst` (exactly their total length).
fn write_data(fields: &[Field<'_>], dst: &mut [u8]) {
    let mut at = 0;
    for f in fields {
        dst[at..at + f.data.len()].copy_from_slice(f.data);
        at += f.data.len();
    }
}

/// The header fields of an output: `version`, `server`, `step` and `envs`.
pub fn output_meta<'a>(server: &str, step: u64, envs: usize) -> BTreeMap<&'a str, String> {
    BTreeMap::from([
        ("version", corral_sim::obs::LAYOUT_VERSION.to_string()),
        ("server", server.to_string()),
        ("step", step.to_string()),
        ("envs", envs.to_string()),
    ])
}

/// The layout of an output's data section: a JSON object of tensor name to `dtype`, `shape`
/// and `data_offsets` (as in a safetensors header, without `__metadata__`), and its length
/// in bytes. It is fixed for a `VecArena`, whatever the step.
pub fn output_layout(out: &StepOutput) -> (serde_json::Value, usize) {
    let fields = fields(out);
    let (table, len) = table(&fields);
    let map = table
        .into_iter()
        .map(|(name, info)| (name.to_string(), serde_json::to_value(info).unwrap_or_default()))
        .collect::<serde_json::Map<_, _>>();
    (serde_json::Value::Object(map), len)
}

/// Writes the data section of `out` (laid out as [`output_layout`] says) into `dst`, which
/// must be at least that long.
pub fn write_output_data(out: &StepOutput, dst: &mut [u8]) -> Result<(), WireError> {
    let fields = fields(out);
    let len = fields.iter().map(|f| f.data.len()).sum::<usize>();
    let room = dst.len();
    let dst = dst
        .get_mut(..len)
        .ok_or_else(|| WireError(format!("an output of {len} bytes does not fit a {room}-byte slot")))?;
    write_data(&fields, dst);
    Ok(())
}

/// Serialises every buffer of `out` with the header fields into a buffer from `alloc`, which
/// is given the exact size in bytes and must return a buffer of that length.
pub fn encode_output_into<B: AsMut<[u8]>>(
    out: &StepOutput,
    server: &str,
    step: u64,
    alloc: impl FnOnce(usize) -> Result<B, WireError>,
) -> Result<B, WireError> {
    let fields = fields(out);
    let head = header(&fields, &output_meta(server, step, out.envs))?;
    let total = head.len() + fields.iter().map(|f| f.data.len()).sum::<usize>();
    let mut buf = alloc(total)?;
    let dst = buf.as_mut();
    if dst.len() != total {
        return Err(WireError(format!("output buffer of {} bytes for a {total}-byte output", dst.len())));
    }
    dst[..head.len()].copy_from_slice(&head);
    write_data(&fields, &mut dst[head.len()..]);
    Ok(buf)
}

/// Serialises every buffer of `out` with the header fields into a new `Vec`.
pub fn encode_output(out: &StepOutput, server: &str, step: u64) -> Result<Vec<u8>, WireError> {
    encode_output_into(out, server, step, |n| Ok(vec![0u8; n]))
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
            TensorView::new(Dtype::F32, shape.clone(), corral_sim::output::FieldData::F32(data).bytes())
                .map(|v| (k.name().to_string(), v))
                .map_err(|e| WireError(format!("encoding actions[{:?}]: {e}", k.name())))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, None).map_err(|e| WireError(format!("encoding actions: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use corral_sim::testing::repo_path;
    use corral_sim::{VecArena, VecArenaOptions};


    fn arena() -> VecArena {
        let cfg = ScenarioConfig::from_file(repo_path("scenarios/smoke-all.toml")).expect("scenario");
        let mut v = VecArena::new(cfg, 3, 1, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("arena");
        v.reset(None, None).expect("reset");
        v
    }

    #[test]
    fn encoded_outputs_read_back_as_the_library_serialises_them() {
        let v = arena();
        let ours = encode_output(v.output(), "s", 7).expect("encode");
        let fields = fields(v.output());
        let views: Vec<_> = fields
            .iter()
            .map(|f| (f.name.clone(), TensorView::new(f.dtype, f.shape.clone(), f.data).expect("view")))
            .collect();
        let meta = output_meta("s", 7, 3).into_iter().map(|(k, v)| (k.to_string(), v)).collect();
        let theirs = safetensors::serialize(views, Some(meta)).expect("serialize");
        let (a, b) = (SafeTensors::deserialize(&ours).expect("ours parses"), SafeTensors::deserialize(&theirs).expect("p"));
        assert_eq!(a.len(), b.len());
        for (name, t) in b.tensors() {
            let o = a.tensor(&name).expect("same names");
            assert_eq!((o.dtype(), o.shape(), o.data()), (t.dtype(), t.shape(), t.data()), "{name}");
        }
        // Same data section, byte for byte: the same order as the library's.
        let (_, len) = output_layout(v.output());
        assert_eq!(ours[ours.len() - len..], theirs[theirs.len() - len..]);
        let meta_of = |x: &[u8]| SafeTensors::read_metadata(x).expect("header").1.metadata().clone();
        assert_eq!(meta_of(&ours), meta_of(&theirs));
    }

    #[test]
    fn every_tensor_is_aligned_to_its_dtype() {
        let v = arena();
        let (layout, _) = output_layout(v.output());
        for (name, t) in layout.as_object().expect("object") {
            let size = match t["dtype"].as_str().expect("dtype") {
                "F32" | "U32" => 4,
                _ => 1,
            };
            assert_eq!(t["data_offsets"][0].as_u64().expect("offset") % size, 0, "{name} is misaligned");
        }
    }

    #[test]
    fn a_slot_too_small_is_an_error() {
        let v = arena();
        let (_, len) = output_layout(v.output());
        let mut small = vec![0u8; len - 1];
        let e = write_output_data(v.output(), &mut small).expect_err("too small");
        assert!(e.0.contains("does not fit"), "{e}");
    }
}
