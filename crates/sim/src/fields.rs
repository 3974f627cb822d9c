//! The output field table: every buffer a batched step writes, listed once.
//!
//! [`kind_fields!`](self) below names each per-kind field (`state` … `team_mask`) and each
//! per-env field (`team_reward` … `global_state`) with its element type, its shape after the
//! robot axis (per kind) or the env axis (per env), its initial value and its [`Role`]
//! (observation, reward, done flag or info: how the consumers nest it). From that one table
//! come the buffers ([`StepOutput`], [`KindBuffers`]), their sizes
//! ([`StepOutput::bytes_for`](crate::output::StepOutput::bytes_for)), the per-env row
//! views the step writes through ([`EnvRows`], [`KindRows`]), the shapes and dtypes of
//! [`crate::obs::ObsSpec`] ([`field_specs`]) and the flat `kind/field` list every consumer reads
//! ([`StepOutput::fields`]: the Python views and snapshots, the server's wire encoding). A new field is one line here plus the code that fills it.
//!
//! The layout constants (vector, runner, team and state fields; list capacities) live here
//! too, so the table depends on nothing but the scenario; [`crate::obs`] re-exports them.

use crate::kind::{RobotKind, Team};
use crate::metrics::Metric;
use crate::rewards::RewardTerm;
use crate::scenario::ScenarioConfig;

/// Fields of every robot's vector observation. Positions are divided by the arena size
/// (`max(width, height)`), velocities by the robot's max speed, `time` is `step / max_steps`.
pub const VEC_FIELDS: [&str; 9] = ["x", "y", "z", "cos_theta", "sin_theta", "vx", "vy", "vz", "time"];
/// Length of the vector observation.
pub const VEC_DIM: usize = VEC_FIELDS.len();

/// Fields of a runner entry: absolute position and position in the robot's frame (forward,
/// left; north-up for observers) over the arena size, distance over the arena size, and the
/// age of the information over `comms.max_age` (entries older than that are dropped), and
/// `assigned`: 1 in an observer's entry of the runner it follows (the pairing of the
/// observer-distance reward and the follow metric, fixed at reset when observers and runners
/// are as many, else the nearest runner), 0 everywhere else; then the runner's velocity at
/// its detection over the runner's max speed, in the world frame (`vx`, `vy`) and in the
/// robot's (`v_forward`, `v_left`), 0 unless `comms.runner_velocity`.
pub const RUNNER_FIELDS: [&str; 11] =
    ["x", "y", "forward", "left", "distance", "age_s", "assigned", "vx", "vy", "v_forward", "v_left"];
/// Length of a runner entry.
pub const RUNNER_DIM: usize = RUNNER_FIELDS.len();

/// Fields of a team entry (communication robots only): pose and velocity like the vector
/// observation, then a one-hot of the teammate's kind.
pub const TEAM_FIELDS: [&str; 11] =
    ["x", "y", "z", "cos_theta", "sin_theta", "vx", "vy", "vz", "is_catcher", "is_observer", "is_communication"];
/// Length of a team entry.
pub const TEAM_DIM: usize = TEAM_FIELDS.len();

/// Fields of a robot's true state row: `x, y, z` (m), `theta` (rad), `vx, vy, vz` (m/s).
pub const STATE_FIELDS: [&str; 7] = ["x", "y", "z", "theta", "vx", "vy", "vz"];
/// Length of a robot's true state row.
pub const STATE_DIM: usize = STATE_FIELDS.len();

/// Fields per robot of the global state; the state ends with one `time` field.
pub const STATE_ROBOT_FIELDS: [&str; 9] = ["x", "y", "z", "cos_theta", "sin_theta", "vx", "vy", "vz", "alive"];

/// Capacity of the runner list of a scenario.
pub fn runner_capacity(cfg: &ScenarioConfig) -> usize {
    match cfg.comms.max_runner_entries {
        0 => cfg.robots.count(RobotKind::Runner),
        k => k as usize,
    }
}

/// Capacity of the team list of `kind` (communication robots see the whole catching team).
pub fn team_capacity(cfg: &ScenarioConfig, kind: RobotKind) -> usize {
    if kind == RobotKind::Communication {
        RobotKind::ALL.iter().filter(|k| k.team() == Team::Catching).map(|&k| cfg.robots.count(k)).sum()
    } else {
        0
    }
}

/// Length of the global state.
pub fn global_state_dim(cfg: &ScenarioConfig) -> usize {
    cfg.robots.total() * STATE_ROBOT_FIELDS.len() + 1
}

/// What an output buffer is for, so that every consumer nests the flat `kind/field` views
/// the same way (Python's `obs, rewards, terminated, truncated, info`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// A robot's observation (`obs[kind][field]`); a buffer with an empty dimension (a
    /// kind without teammate entries, a grid without a pool) is not one.
    Obs,
    /// The per-robot reward (`rewards[kind]`).
    Reward,
    /// Episode end flags (`terminated`, `truncated`).
    Done,
    /// Everything else (`info[field][kind]` per kind, `info[field]` per env).
    Info,
}

impl Role {
    /// The name in the spec (`obs`, `reward`, `done`, `info`).
    pub fn name(self) -> &'static str {
        match self {
            Role::Obs => "obs",
            Role::Reward => "reward",
            Role::Done => "done",
            Role::Info => "info",
        }
    }
}

/// Element type of an output buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Dtype {
    /// `f32`.
    F32,
    /// `u32`.
    U32,
    /// `u8`.
    U8,
    /// `bool` (one byte, 0 or 1).
    Bool,
}

impl Dtype {
    /// The numpy dtype name (`float32`, `uint32`, `uint8`, `bool`).
    pub fn numpy(self) -> &'static str {
        match self {
            Dtype::F32 => "float32",
            Dtype::U32 => "uint32",
            Dtype::U8 => "uint8",
            Dtype::Bool => "bool",
        }
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::F32 | Dtype::U32 => 4,
            Dtype::U8 | Dtype::Bool => 1,
        }
    }
}

/// A borrowed output buffer with its element type.
#[derive(Clone, Copy, Debug)]
pub enum FieldData<'a> {
    /// `f32` elements.
    F32(&'a [f32]),
    /// `u32` elements.
    U32(&'a [u32]),
    /// `u8` elements.
    U8(&'a [u8]),
    /// `bool` elements.
    Bool(&'a [bool]),
}

impl<'a> FieldData<'a> {
    /// The element type.
    pub fn dtype(&self) -> Dtype {
        match self {
            FieldData::F32(_) => Dtype::F32,
            FieldData::U32(_) => Dtype::U32,
            FieldData::U8(_) => Dtype::U8,
            FieldData::Bool(_) => Dtype::Bool,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            FieldData::F32(s) => s.len(),
            FieldData::U32(s) => s.len(),
            FieldData::U8(s) => s.len(),
            FieldData::Bool(s) => s.len(),
        }
    }

    /// Whether the buffer has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The buffer's bytes in native (little-endian on every supported target) order.
    pub fn bytes(&self) -> &'a [u8] {
        fn raw<T: Copy>(s: &[T]) -> &[u8] {
            // SAFETY: only instantiated with f32, u32, u8 and bool, whose bytes are all
            // initialised; the slice covers exactly the same memory.
            unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<u8>(), std::mem::size_of_val(s)) }
        }
        match *self {
            FieldData::F32(s) => raw(s),
            FieldData::U32(s) => raw(s),
            FieldData::U8(s) => s,
            FieldData::Bool(s) => raw(s),
        }
    }
}

/// Element types an output buffer can hold.
pub trait Element: Copy + Send + 'static {
    /// The element type's [`Dtype`].
    const DTYPE: Dtype;
    /// `data` tagged with its type.
    fn data(data: &[Self]) -> FieldData<'_>;
}

macro_rules! element {
    ($($t:ty => $d:ident),*) => {$(
        impl Element for $t {
            const DTYPE: Dtype = Dtype::$d;
            fn data(data: &[Self]) -> FieldData<'_> {
                FieldData::$d(data)
            }
        }
    )*};
}
element!(f32 => F32, u32 => U32, u8 => U8, bool => Bool);

/// The sizes per-kind shapes are written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KindDims {
    /// Robots of the kind per env.
    pub robots: usize,
    /// Grid side N of the kind.
    pub grid: usize,
    /// Side of the kind's network-form grid (`GridConfig::pooled_side`; 0: not written).
    pub pooled: usize,
    /// Channels of the network-form grid (the categories; 0 when it is not written).
    pub channels: usize,
    /// Capacity of the runner list.
    pub runner_cap: usize,
    /// Capacity of the team list (0 but for communication robots).
    pub team_cap: usize,
}

impl KindDims {
    /// The sizes of `kind` in `cfg`.
    pub fn new(cfg: &ScenarioConfig, kind: RobotKind) -> Self {
        Self {
            robots: cfg.robots.count(kind),
            grid: cfg.robots.grid(kind).size as usize,
            pooled: cfg.robots.grid(kind).pooled_side() as usize,
            channels: if cfg.robots.grid(kind).pool > 0 { corral_sensors::Category::COUNT } else { 0 },
            runner_cap: runner_capacity(cfg),
            team_cap: team_capacity(cfg, kind),
        }
    }
}

/// The sizes per-env shapes are written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EnvDims {
    /// Length S of the global state.
    pub state_dim: usize,
}

impl EnvDims {
    /// The sizes of `cfg`.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        Self { state_dim: global_state_dim(cfg) }
    }
}

/// Name, dtype and per-env shape of one output buffer (the batched array is `(envs, *shape)`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FieldSpec {
    /// The kind of a per-kind field (`None` for per-env fields).
    pub kind: Option<RobotKind>,
    /// Field name (`grid`, `terminated`, …).
    pub name: &'static str,
    /// Element type.
    pub dtype: Dtype,
    /// Shape after the env axis (per-kind fields start with the robot axis).
    pub shape: Vec<usize>,
    /// What the buffer is for.
    pub role: Role,
}

impl FieldSpec {
    /// The flat name: `<kind>/<field>` for per-kind fields, the field name otherwise.
    pub fn key(&self) -> String {
        key(self.kind, self.name)
    }
}

fn key(kind: Option<RobotKind>, name: &str) -> String {
    match kind {
        Some(k) => format!("{}/{name}", k.name()),
        None => name.to_string(),
    }
}

/// One output buffer of a [`crate::output::StepOutput`]: name, per-env shape and data.
#[derive(Clone, Debug)]
pub struct Field<'a> {
    /// The kind of a per-kind field (`None` for per-env fields).
    pub kind: Option<RobotKind>,
    /// Field name (`grid`, `terminated`, …).
    pub name: &'static str,
    /// Shape after the env axis.
    pub shape: Vec<usize>,
    /// What the buffer is for.
    pub role: Role,
    /// The data, `envs × shape` elements.
    pub data: FieldData<'a>,
}

impl Field<'_> {
    /// The flat name: `<kind>/<field>` for per-kind fields, the field name otherwise.
    pub fn key(&self) -> String {
        key(self.kind, self.name)
    }

    /// The batched shape `(envs, *shape)`.
    pub fn batched_shape(&self, envs: usize) -> Vec<usize> {
        std::iter::once(envs).chain(self.shape.iter().copied()).collect()
    }
}

/// A buffer split into equal per-env rows, shareable across rayon workers.
pub(crate) struct Raw<T> {
    ptr: *mut T,
    row: usize,
    len: usize,
}

impl<T> Clone for Raw<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Raw<T> {}

// SAFETY: a `Raw` only hands out disjoint rows (see `Raw::row`), each to one worker.
unsafe impl<T: Send> Send for Raw<T> {}
// SAFETY: as above; shared access never aliases a row.
unsafe impl<T: Send> Sync for Raw<T> {}

impl<T> Raw<T> {
    fn new(buf: &mut [T], row: usize) -> Self {
        Self { ptr: buf.as_mut_ptr(), row, len: buf.len() }
    }

    /// Row `e` of the buffer.
    ///
    /// # Safety
    /// The buffer must outlive `'a`, and no two live borrows may use the same `e`.
    unsafe fn row<'a>(self, e: usize) -> &'a mut [T] {
        assert!((e + 1) * self.row <= self.len, "env row out of range");
        if self.row == 0 {
            return &mut [];
        }
        // SAFETY: in bounds (checked above); disjointness is the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(e * self.row), self.row) }
    }
}

/// Generates the buffers, row views and specs of the table below (one line per field:
/// `name: type = [shape after the robot or env axis], initial value => Role;`).
macro_rules! field_table {
    (
        kind($kd:ident) { $( $(#[$kdoc:meta])* $kname:ident : $kty:ty = [$($kdim:expr),*], $kinit:expr => $krole:ident; )* }
        env($ed:ident) { $( $(#[$edoc:meta])* $ename:ident : $ety:ty = [$($edim:expr),*], $einit:expr => $erole:ident; )* }
    ) => {
        /// Outputs of one robot kind for every env, `(envs, robots, …)` each.
        #[derive(Clone, Debug)]
        pub struct KindBuffers {
            /// The kind.
            pub kind: RobotKind,
            /// Its sizes.
            pub dims: KindDims,
            $( $(#[$kdoc])* pub $kname: Vec<$kty>, )*
        }

        impl KindBuffers {
            pub(crate) fn new(kind: RobotKind, dims: KindDims, envs: usize) -> Self {
                let $kd = &dims;
                Self {
                    kind,
                    $( $kname: vec![$kinit; envs * $kd.robots $(* $kdim)*], )*
                    dims,
                }
            }

            /// Every buffer of the kind, in table order.
            pub fn fields(&self) -> Vec<Field<'_>> {
                let $kd = &self.dims;
                vec![$( Field {
                    kind: Some(self.kind),
                    name: stringify!($kname),
                    shape: vec![$kd.robots $(, $kdim)*],
                    role: Role::$krole,
                    data: <$kty as Element>::data(&self.$kname),
                }, )*]
            }

            fn raw(&mut self) -> RawKind {
                let $kd = self.dims;
                RawKind { $( $kname: Raw::new(&mut self.$kname, $kd.robots $(* $kdim)*), )* }
            }
        }

        /// Specs of the per-kind fields of a kind with sizes `dims`, in table order.
        pub fn kind_field_specs(kind: RobotKind, dims: &KindDims) -> Vec<FieldSpec> {
            let $kd = dims;
            vec![$( FieldSpec {
                kind: Some(kind),
                name: stringify!($kname),
                dtype: <$kty as Element>::DTYPE,
                shape: vec![$kd.robots $(, $kdim)*],
                role: Role::$krole,
            }, )*]
        }

        /// Everything one batched step produces: per-kind buffers, then the per-env ones.
        #[derive(Clone, Debug)]
        pub struct StepOutput {
            /// Number of envs.
            pub envs: usize,
            /// Length S of the global state.
            pub state_dim: usize,
            /// Per-kind outputs, indexed by `RobotKind as usize`.
            pub kinds: [KindBuffers; RobotKind::COUNT],
            $( $(#[$edoc])* pub $ename: Vec<$ety>, )*
        }

        impl StepOutput {
            /// Buffers for `envs` arenas of `cfg`, every field at its initial value.
            pub fn new(cfg: &ScenarioConfig, envs: usize) -> Self {
                let dims = EnvDims::new(cfg);
                let $ed = &dims;
                Self {
                    envs,
                    state_dim: $ed.state_dim,
                    kinds: RobotKind::ALL.map(|k| KindBuffers::new(k, KindDims::new(cfg, k), envs)),
                    $( $ename: vec![$einit; envs $(* $edim)*], )*
                }
            }

            /// Every buffer, per kind in buffer order and then per env, each named like its
            /// [`FieldSpec`] (`<kind>/<field>` or the field name).
            pub fn fields(&self) -> Vec<Field<'_>> {
                let dims = EnvDims { state_dim: self.state_dim };
                let $ed = &dims;
                let mut v: Vec<Field<'_>> = self.kinds.iter().flat_map(KindBuffers::fields).collect();
                v.extend([$( Field {
                    kind: None,
                    name: stringify!($ename),
                    shape: vec![$($edim),*],
                    role: Role::$erole,
                    data: <$ety as Element>::data(&self.$ename),
                }, )*]);
                v
            }

            /// Raw views for writing envs in parallel.
            pub(crate) fn raw(&mut self) -> RawOutput {
                let $ed = EnvDims { state_dim: self.state_dim };
                RawOutput {
                    kinds: self.kinds.each_mut().map(|k| k.raw()),
                    env: RawEnv { $( $ename: Raw::new(&mut self.$ename, 1 $(* $edim)*), )* },
                }
            }
        }

        /// Specs of the per-env fields of sizes `dims`, in table order.
        pub fn env_field_specs(dims: &EnvDims) -> Vec<FieldSpec> {
            let $ed = dims;
            vec![$( FieldSpec {
                kind: None,
                name: stringify!($ename),
                dtype: <$ety as Element>::DTYPE,
                shape: vec![$($edim),*],
                role: Role::$erole,
            }, )*]
        }

        #[derive(Clone, Copy)]
        struct RawKind { $( $kname: Raw<$kty>, )* }

        #[derive(Clone, Copy)]
        struct RawEnv { $( $ename: Raw<$ety>, )* }

        /// Mutable rows of one env's buffers of one kind (each `(robots, …)`).
        pub struct KindRows<'a> {
            $( $(#[$kdoc])* pub $kname: &'a mut [$kty], )*
        }

        /// Mutable rows of one env: per kind, then the per-env fields (each `(…)`).
        pub struct EnvRows<'a> {
            /// Per-kind rows, indexed by `RobotKind as usize`.
            pub kinds: [KindRows<'a>; RobotKind::COUNT],
            $( $(#[$edoc])* pub $ename: &'a mut [$ety], )*
        }

        impl RawOutput {
            /// The rows of env `e`.
            ///
            /// # Safety
            /// The buffers must outlive `'a` and not be touched otherwise meanwhile, and no
            /// two live views may share an `e`.
            pub(crate) unsafe fn env<'a>(&self, e: usize) -> EnvRows<'a> {
                // SAFETY: forwarded contract of `Raw::row`.
                unsafe {
                    EnvRows {
                        kinds: self.kinds.map(|k| KindRows { $( $kname: k.$kname.row(e), )* }),
                        $( $ename: self.env.$ename.row(e), )*
                    }
                }
            }
        }
    };
}

// The table. Per kind: `name: type = [shape after the robot axis], initial value;`
// (`d`: the kind's `KindDims`). Per env: `[shape after the env axis]` (`d`: `EnvDims`).
field_table! {
    kind(d) {
        /// True state, `f32 (envs, robots, STATE_DIM)`.
        state: f32 = [STATE_DIM], 0.0 => Info;
        /// Reward this step, `f32 (envs, robots)`.
        reward: f32 = [], 0.0 => Reward;
        /// Reward terms this step, `f32 (envs, robots, RewardTerm::COUNT)`.
        reward_terms: f32 = [RewardTerm::COUNT], 0.0 => Info;
        /// Whether each robot is in play, `bool (envs, robots)`.
        alive: bool = [], false => Info;
        /// Grid sensor bit masks, `u8 (envs, robots, N, N)`.
        grid: u8 = [d.grid, d.grid], 0 => Obs;
        /// Network-form grid, `u8 (envs, robots, C, n, n)`: channel c of a block is 1 where
        /// category c touches any of its `pool × pool` cells (`robots.<kind>.grid.pool`; an
        /// empty `(envs, robots, 0, 0, 0)` buffer when the pool is 0).
        grid_channels: u8 = [d.channels, d.pooled, d.pooled], 0 => Obs;
        /// Vector observation, `f32 (envs, robots, VEC_DIM)`.
        vec: f32 = [VEC_DIM], 0.0 => Obs;
        /// Known runners, `f32 (envs, robots, K, RUNNER_DIM)`.
        runners: f32 = [d.runner_cap, RUNNER_DIM], 0.0 => Obs;
        /// Valid runner entries, `bool (envs, robots, K)`.
        runners_mask: bool = [d.runner_cap], false => Obs;
        /// Teammates, `f32 (envs, robots, K_team, TEAM_DIM)`.
        team: f32 = [d.team_cap, TEAM_DIM], 0.0 => Obs;
        /// Valid team entries, `bool (envs, robots, K_team)`.
        team_mask: bool = [d.team_cap], false => Obs;
    }
    env(d) {
        /// Group reward per team this step, `f32 (envs, 2)` (catching, runner).
        team_reward: f32 = [Team::ALL.len()], 0.0 => Info;
        /// Episode ended by a terminal event, `bool (envs)`.
        terminated: bool = [], false => Done;
        /// Episode cut at `episode.max_steps`, `bool (envs)`.
        truncated: bool = [], false => Done;
        /// Steps since the env's reset, `u32 (envs)`.
        episode_step: u32 = [], 0 => Info;
        /// The env was reset by this call (reset, or next-step auto-reset), `bool (envs)`.
        reset: bool = [], false => Info;
        /// An episode finished in this call and its metrics are in `metrics`, `bool (envs)`.
        episode_done: bool = [], false => Info;
        /// Metrics of the episode that finished, `f32 (envs, Metric::COUNT)`; NaN elsewhere.
        metrics: f32 = [Metric::COUNT], f32::NAN => Info;
        /// Global state for centralised critics, `f32 (envs, S)` (see [`crate::obs::ObsSpec`]).
        global_state: f32 = [d.state_dim], 0.0 => Info;
    }
}

/// Every field of `cfg`'s outputs: per kind in buffer order, then per env.
pub fn field_specs(cfg: &ScenarioConfig) -> Vec<FieldSpec> {
    let mut v: Vec<FieldSpec> =
        RobotKind::ALL.into_iter().flat_map(|k| kind_field_specs(k, &KindDims::new(cfg, k))).collect();
    v.extend(env_field_specs(&EnvDims::new(cfg)));
    v
}

/// Raw per-env views of every buffer.
#[derive(Clone, Copy)]
pub(crate) struct RawOutput {
    kinds: [RawKind; RobotKind::COUNT],
    env: RawEnv,
}
