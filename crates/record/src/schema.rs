//! The `corral.v1.StepInfo` message: the SDK's `Encode` derive gives its protobuf encoding and
//! descriptor; [`step_schema`] moves the descriptor into the versioned package `corral.v1`
//! (the derive names the package after the struct) so readers see [`SCHEMA_STEP`].

use std::borrow::Cow;

use foxglove::messages::Timestamp;
use foxglove::prost_types::{DescriptorProto, FileDescriptorSet};
use foxglove::{Encode, Schema};
use prost::Message as _;

use crate::SCHEMA_STEP;

/// A named number (a reward of a robot or team, a metric).
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct NamedValue {
    /// Agent, team or metric name.
    pub name: String,
    /// Its value.
    pub value: f32,
}

/// A named flag (whether a robot is in play).
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct NamedFlag {
    /// Agent name.
    pub name: String,
    /// Its value.
    pub value: bool,
}

/// One recorded step of one env ([`crate::TOPIC_STEP`]): where it is in its episode, the
/// step's rewards (per team and per robot, by agent name), which robots are in play and, on
/// the step that ends an episode, the episode's metrics (empty otherwise).
#[derive(Clone, Debug, PartialEq, foxglove::Encode)]
pub struct StepInfo {
    /// Simulated time of the step.
    pub timestamp: Timestamp,
    /// Episode number within the recording (0-based).
    pub episode: u64,
    /// Step within the episode (0: the reset state).
    pub step: u32,
    /// The env was reset at this step.
    pub reset: bool,
    /// The episode ended by a terminal condition.
    pub terminated: bool,
    /// The episode ended by the step limit.
    pub truncated: bool,
    /// The episode ended at this step.
    pub episode_done: bool,
    /// Team rewards (`catching`, `evading`).
    pub team_reward: Vec<NamedValue>,
    /// Every robot's reward.
    pub rewards: Vec<NamedValue>,
    /// Every robot's in-play flag.
    pub alive: Vec<NamedFlag>,
    /// The episode's metrics when `episode_done`, by metric name.
    pub metrics: Vec<NamedValue>,
}

/// The protobuf schema of [`StepInfo`], named [`SCHEMA_STEP`].
pub fn step_schema() -> Schema {
    let derived = <StepInfo as Encode>::get_schema().expect("the derive gives a schema");
    let (old_pkg, _) = derived.name.rsplit_once('.').expect("a qualified name");
    let (new_pkg, _) = SCHEMA_STEP.rsplit_once('.').expect("a qualified name");
    let mut set = FileDescriptorSet::decode(derived.data.as_ref()).expect("the derive's descriptor decodes");
    let renamed = |name: &mut Option<String>| {
        if let Some(n) = name.as_mut() {
            if let Some(rest) = n.strip_prefix(&format!(".{old_pkg}.")) {
                *n = format!(".{new_pkg}.{rest}");
            }
        }
    };
    fn walk(m: &mut DescriptorProto, f: &dyn Fn(&mut Option<String>)) {
        for field in &mut m.field {
            f(&mut field.type_name);
        }
        for nested in &mut m.nested_type {
            walk(nested, f);
        }
    }
    for file in &mut set.file {
        if file.package.as_deref() == Some(old_pkg) {
            file.package = Some(new_pkg.to_string());
            file.name = Some(format!("{}/StepInfo.proto", new_pkg.replace('.', "/")));
        }
        for m in &mut file.message_type {
            walk(m, &renamed);
        }
    }
    Schema { name: SCHEMA_STEP.to_string(), encoding: derived.encoding, data: Cow::Owned(set.encode_to_vec()) }
}

/// [`StepInfo`] under its versioned schema name (what the step channel logs).
pub(crate) struct Versioned<'a>(pub &'a StepInfo);

impl Encode for Versioned<'_> {
    type Error = <StepInfo as Encode>::Error;

    fn get_schema() -> Option<Schema> {
        Some(crate::STEP_SCHEMA.clone())
    }

    fn get_message_encoding() -> String {
        <StepInfo as Encode>::get_message_encoding()
    }

    fn encode(&self, buf: &mut impl foxglove::bytes::BufMut) -> Result<(), Self::Error> {
        self.0.encode(buf)
    }

    fn encoded_len(&self) -> Option<usize> {
        self.0.encoded_len()
    }
}
