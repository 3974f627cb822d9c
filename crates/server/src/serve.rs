//! `corral-server serve`: a `VecArena` served over Eclipse Zenoh.
//!
//! Key space (`<id>` = server id): queryables `corral/v1/<id>/spec`, `…/reset`, `…/step`
//! (one queryable on `corral/v1/<id>/**` dispatching on the last segment, so unknown keys
//! get an error reply), publishers `…/obs` (every step's output; congestion control
//! `Drop`, so slow monitors never stall query-driven stepping; streamed steps publish with
//! `Block`, as the streaming learner waits for them), `…/stats` (throughput every 2 s) and
//! `…/errors` (errors of streamed requests), subscriber `…/act` (streaming mode: each
//! complete action batch is stepped and its output published on `…/obs`), `…/ready` (slot
//! replies of streamed steps, see below), and the liveliness token `corral/v1/<id>`.
//!
//! Requests: `spec` takes no payload and replies JSON; `reset` takes an optional JSON
//! payload `{"seed": u64, "mask": [bool; envs]}`; `step` takes an action batch (see
//! [`crate::wire`]). `reset` and `step` reply with the batched output. Bad requests get an
//! error reply (`reply_err`, JSON `{"error": "..."}`) and leave the state as it was.
//!
//! Same-host clients: unless shared memory is off (`--no-shm`), the server writes outputs
//! into the output slots of [`crate::slots`] on request and the spec describes them
//! (`"slots"`). A `reset` or `step` query with the parameter `out=slot` (or an `…/act`
//! sample with the attachment `out=slot`) gets the JSON `{"token", "slot", "step", "server",
//! "envs", "version"}` instead of the output; streamed steps publish it on `…/ready`. Other
//! replies and `…/obs` publications are allocated in a zenoh shared-memory pool, which zenoh
//! hands to same-host peers in place and sends to others as bytes.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::Context;
use corral_sim::{ScenarioConfig, VecArena, VecArenaOptions};
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::sample::Sample;
use zenoh::shm::{GarbageCollect, PosixShmProviderBackend, ShmProvider, ShmProviderBuilder, ZShmMut};
use zenoh::Wait;

use crate::slots::OutputSlots;
use crate::wire::{self, WireError};

/// Largest request payload accepted, in bytes.
pub const MAX_REQUEST_BYTES: usize = 64 << 20;
/// Zenoh endpoint the server listens on by default (loopback only).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7450";
/// Receive buffer per zenoh link in the default config, in bytes.
pub const RX_BUFFER_BYTES: usize = 16 << 20;
/// Seconds between two `…/stats` messages.
const STATS_PERIOD: Duration = Duration::from_secs(2);
/// Step outputs the shared-memory pool holds at once (replies and monitors still reading).
const SHM_OUTPUTS: usize = 8;
/// Largest shared-memory pool, in bytes.
const MAX_SHM_POOL_BYTES: usize = 1 << 30;

/// Network settings shared by the serving subcommands.
#[derive(clap::Args, Debug, Clone)]
pub struct ZenohArgs {
    /// Zenoh JSON5 config file; replaces the safe defaults (loopback only, no multicast scouting).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint(s) to listen on when no config file is given.
    #[arg(long, default_value = DEFAULT_LISTEN)]
    pub listen: Vec<String>,
    /// Endpoint(s) to connect to (e.g. a zenohd router) when no config file is given.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Send every byte over the links, never through shared memory or output slots (also
    /// over a config file's `transport/shared_memory/enabled`).
    #[arg(long)]
    pub no_shm: bool,
}

impl ZenohArgs {
    /// The zenoh config: the file if given, else peer mode on the listen endpoints,
    /// multicast scouting off.
    pub fn config(&self) -> anyhow::Result<zenoh::Config> {
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| anyhow::anyhow!("zenoh config `{k}` = {v}: {e}"))
        };
        if let Some(path) = &self.zenoh_config {
            let mut c = zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("zenoh config {}: {e}", path.display()))?;
            if self.no_shm {
                set(&mut c, "transport/shared_memory/enabled", "false".into())?;
            }
            return Ok(c);
        }
        let mut c = zenoh::Config::default();
        set(&mut c, "mode", "\"peer\"".into())?;
        set(&mut c, "listen/endpoints", serde_json::to_string(&self.listen)?)?;
        set(&mut c, "connect/endpoints", serde_json::to_string(&self.connect)?)?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "true".into())?;
        // PERF: step outputs are megabytes; a large receive buffer cuts the syscalls per message.
        set(&mut c, "transport/link/rx/buffer_size", RX_BUFFER_BYTES.to_string())?;
        // NOTE: zenoh only uses shared memory with peers on the same host; others get bytes.
        set(&mut c, "transport/shared_memory/enabled", (!self.no_shm).to_string())?;
        Ok(c)
    }
}

/// Arguments of `serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    #[command(flatten)]
    pub scenario: crate::ScenarioArgs,
    /// Arenas served as one batch.
    #[arg(long, default_value_t = 64)]
    pub envs: usize,
    /// Server id (the `<id>` in `corral/v1/<id>/...`).
    #[arg(long, default_value = "default")]
    pub id: String,
    /// Base seed of the arenas.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulation worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

enum Msg {
    Query(Query),
    Act(Sample),
}

/// Where an encoded output lives: zenoh shared memory (same-host peers read it in place) or
/// the heap (the pool is full or shared memory is off).
enum OutBuf {
    Shm(ZShmMut),
    Heap(Vec<u8>),
}

impl AsMut<[u8]> for OutBuf {
    fn as_mut(&mut self) -> &mut [u8] {
        match self {
            OutBuf::Shm(b) => b.as_mut(),
            OutBuf::Heap(v) => v.as_mut(),
        }
    }
}

impl From<OutBuf> for ZBytes {
    fn from(b: OutBuf) -> ZBytes {
        match b {
            OutBuf::Shm(b) => b.into(),
            OutBuf::Heap(v) => v.into(),
        }
    }
}

/// Allocates output buffers from a shared-memory pool, falling back to the heap.
struct Outputs {
    pool: Option<ShmProvider<PosixShmProviderBackend>>,
    /// The pool was full once (logged once).
    warned: bool,
}

impl Outputs {
    /// A pool for [`SHM_OUTPUTS`] outputs of `bytes` each, when shared memory is enabled.
    fn new(config: &zenoh::Config, bytes: usize) -> Outputs {
        let enabled = config.get_json("transport/shared_memory/enabled").map(|v| v != "false").unwrap_or(true);
        if !enabled {
            return Outputs { pool: None, warned: false };
        }
        let size = (bytes * SHM_OUTPUTS).clamp(1 << 20, MAX_SHM_POOL_BYTES);
        let pool = match ShmProviderBuilder::default_backend(size).wait() {
            Ok(p) => Some(p),
            Err(e) => {
                tracing::warn!("no shared-memory pool of {size} bytes ({e}); outputs go over the links");
                None
            }
        };
        Outputs { pool, warned: false }
    }

    fn alloc(&mut self, len: usize) -> OutBuf {
        if let Some(pool) = &self.pool {
            match pool.alloc(len).with_policy::<GarbageCollect>().wait() {
                Ok(b) => return OutBuf::Shm(b),
                Err(e) if !self.warned => {
                    self.warned = true;
                    tracing::warn!("shared-memory pool exhausted ({e:?}); this output goes over the heap");
                }
                Err(_) => {}
            }
        }
        OutBuf::Heap(vec![0; len])
    }
}

/// Served state: the arenas and the bookkeeping of requests.
struct Server {
    id: String,
    cfg: Arc<ScenarioConfig>,
    envs: VecArena,
    /// A reset has been requested since start (a step before it is an error).
    reset_done: bool,
    steps: u64,
    env_steps_since_stats: u64,
    /// `…/obs` for query-driven steps: congestion control `Drop` (monitors never stall stepping).
    obs: zenoh::pubsub::Publisher<'static>,
    /// `…/obs` for streamed steps: congestion control `Block` (the learner waits for them).
    obs_stream: zenoh::pubsub::Publisher<'static>,
    /// `…/ready`: slot replies of streamed steps asked with `out=slot`.
    ready: zenoh::pubsub::Publisher<'static>,
    errors: zenoh::pubsub::Publisher<'static>,
    outputs: Outputs,
    /// Same-host output slots (absent when shared memory is off or the file failed).
    slots: Option<OutputSlots>,
    /// The last step's output for `…/obs` (`true`: on the streaming publisher), sent after
    /// the reply.
    pending_obs: Option<(bool, ZBytes)>,
}

/// Where a request wants its output: in the reply, or in an output slot.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Out {
    Reply,
    Slot,
}

impl Out {
    /// `out=slot` (query parameter or attachment) or nothing.
    fn parse(value: Option<&str>) -> Result<Out, WireError> {
        match value {
            None | Some("reply") => Ok(Out::Reply),
            Some("slot") => Ok(Out::Slot),
            Some(v) => Err(WireError(format!("unknown output destination out={v:?}; expected reply or slot"))),
        }
    }
}

impl Server {
    fn spec_json(&self) -> String {
        serde_json::json!({
            "version": corral_sim::obs::LAYOUT_VERSION,
            "server": self.id,
            "envs": self.envs.num_envs(),
            "seed": self.envs.seed(),
            "scenario_toml": self.cfg.to_toml_string(),
            "spec": self.envs.spec(),
            "slots": self.slots.as_ref().map(OutputSlots::describe),
        })
        .to_string()
    }

    fn reset(&mut self, payload: &[u8], out: Out) -> Result<ZBytes, WireError> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Reset {
            seed: Option<u64>,
            mask: Option<Vec<bool>>,
        }
        let req: Reset = if payload.is_empty() {
            Reset { seed: None, mask: None }
        } else {
            serde_json::from_slice(payload).map_err(|e| WireError(format!("invalid reset request: {e}")))?
        };
        self.envs.reset(req.seed, req.mask.as_deref()).map_err(|e| WireError(e.to_string()))?;
        self.reset_done = true;
        self.finish_step(false, out)
    }

    /// `out`, if this server can put outputs there.
    fn destination(&self, out: Result<Out, WireError>) -> Result<Out, WireError> {
        match out? {
            Out::Slot if self.slots.is_none() => {
                Err(WireError("this server has no output slots (shared memory is off): ask without out=slot".into()))
            }
            out => Ok(out),
        }
    }

    fn step(&mut self, payload: &[u8], streamed: bool, out: Out) -> Result<ZBytes, WireError> {
        if !self.reset_done {
            return Err(WireError("step before reset: send a reset request first".into()));
        }
        let actions = wire::decode_actions(payload, &self.cfg, self.envs.num_envs())?;
        let t = Instant::now();
        self.envs
            .step([&actions[0], &actions[1], &actions[2], &actions[3]])
            .map_err(|e| WireError(e.to_string()))?;
        tracing::debug!("stepped {} envs in {:?}", self.envs.num_envs(), t.elapsed());
        self.env_steps_since_stats += self.envs.num_envs() as u64;
        self.finish_step(streamed, out)
    }

    /// Writes the current output where `out` says and returns the reply: the encoded output,
    /// or for `Out::Slot` a JSON `{"token", "slot", "step", "server", "envs", "version"}` naming
    /// the slot it is in (streamed steps also publish it on `…/ready`). The output is queued
    /// for `…/obs` ([`Server::publish_obs`], after the reply) when a subscriber matches, and
    /// always for streamed steps that want it there.
    fn finish_step(&mut self, streamed: bool, out: Out) -> Result<ZBytes, WireError> {
        self.steps += 1;
        let slot_reply = match (out, &mut self.slots) {
            (Out::Slot, Some(slots)) => {
                let slot = slots.write(self.envs.output(), self.steps)?;
                let reply = serde_json::json!({
                    "token": slots.token(),
                    "slot": slot,
                    "step": self.steps,
                    "server": self.id,
                    "envs": self.envs.num_envs(),
                    "version": corral_sim::obs::LAYOUT_VERSION,
                });
                Some(ZBytes::from(reply.to_string()))
            }
            (Out::Slot, None) => return Err(WireError("this server has no output slots".into())),
            (Out::Reply, _) => None,
        };
        // NOTE: streamed steps without slots always publish, so a subscriber that the server
        // has not yet seen cannot miss the output it is waiting for.
        let must_publish = streamed && slot_reply.is_none();
        let publisher = if must_publish { &self.obs_stream } else { &self.obs };
        // PERF: skip encoding and publishing when nobody listens; ZBytes clones share the buffer.
        let listening = must_publish || publisher.matching_status().wait().map(|m| m.matching()).unwrap_or(true);
        let encoded = if listening || slot_reply.is_none() {
            let outputs = &mut self.outputs;
            let buf = wire::encode_output_into(self.envs.output(), &self.id, self.steps, |n| Ok(outputs.alloc(n)))?;
            Some(ZBytes::from(buf))
        } else {
            None
        };
        if let (true, Some(bytes)) = (listening, &encoded) {
            self.pending_obs = Some((must_publish, bytes.clone()));
        }
        match (slot_reply, encoded) {
            (Some(reply), _) => {
                if streamed {
                    if let Err(e) = self.ready.put(reply.clone()).wait() {
                        tracing::warn!("publishing on ready failed: {e}");
                    }
                }
                Ok(reply)
            }
            (None, Some(bytes)) => Ok(bytes),
            (None, None) => Err(WireError("internal: no output encoded".into())),
        }
    }

    /// Publishes the output queued by the last step on `…/obs`.
    fn publish_obs(&mut self) {
        if let Some((stream, bytes)) = self.pending_obs.take() {
            let publisher = if stream { &self.obs_stream } else { &self.obs };
            if let Err(e) = publisher.put(bytes).wait() {
                tracing::warn!("publishing on obs failed: {e}");
            }
        }
    }

    fn handle_query(&mut self, q: Query) {
        let key = q.key_expr().as_str().to_string();
        let op = key.rsplit('/').next().unwrap_or("").to_string();
        let started = Instant::now();
        let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let out = self.destination(Out::parse(q.parameters().get("out")));
        let result = if payload.len() > MAX_REQUEST_BYTES {
            Err(WireError(format!(
                "request of {} bytes exceeds the limit of {MAX_REQUEST_BYTES} bytes",
                payload.len()
            )))
        } else {
            match op.as_str() {
                "spec" => Ok(ZBytes::from(self.spec_json())),
                "reset" => out.and_then(|out| self.reset(&payload, out)),
                "step" => out.and_then(|out| self.step(&payload, false, out)),
                _ => Err(WireError(format!("unknown key `{key}`: this server answers spec, reset and step"))),
            }
        };
        let handled = started.elapsed();
        let sent = match result {
            Ok(bytes) => {
                // PERF: express replies skip the batching queue.
                let sent = q.reply(q.key_expr().clone(), bytes).express(true).wait();
                tracing::debug!("{key}: handled in {handled:?}, replied after {:?}", started.elapsed());
                sent
            }
            Err(e) => {
                tracing::info!("{key}: {e}");
                q.reply_err(serde_json::json!({ "error": e.0 }).to_string()).wait()
            }
        };
        if let Err(e) = sent {
            tracing::warn!("{key}: the reply could not be sent (client gone?): {e}");
        }
        // PERF: monitors get the output after the learner has its reply.
        self.publish_obs();
    }

    fn handle_act(&mut self, sample: Sample) {
        let payload = sample.payload().to_bytes();
        let attachment = sample.attachment().map(|a| a.to_bytes());
        let out = self.destination(match attachment.as_deref() {
            None => Ok(Out::Reply),
            Some(a) => match std::str::from_utf8(a).ok().and_then(|a| a.strip_prefix("out=")) {
                Some(v) => Out::parse(Some(v)),
                None => Err(WireError("the act attachment must be out=slot or out=reply".into())),
            },
        });
        let result = if payload.len() > MAX_REQUEST_BYTES {
            Err(WireError(format!("action batch of {} bytes exceeds the limit", payload.len())))
        } else {
            out.and_then(|out| self.step(&payload, true, out).map(|_| ()))
        };
        if let Err(e) = result {
            tracing::info!("act: {e}");
            let _ = self.errors.put(serde_json::json!({ "error": e.0 }).to_string()).wait();
        }
        self.publish_obs();
    }
}

/// Runs the server until Ctrl-C / SIGTERM.
pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let cfg = args.scenario.load()?;
    if args.id.is_empty() || args.id.contains(['/', '*', '$', '?', '#']) {
        anyhow::bail!("server id {:?} must be non-empty and free of / * $ ? #", args.id);
    }
    // NOTE: beside the batch, the server keeps one encoded output and two output slots.
    corral_sim::memory::check_fits(&cfg, args.envs, 3, corral_sim::memory::available_bytes())
        .map_err(|e| anyhow::anyhow!("--envs {}: {e}", args.envs))?;
    let opts = VecArenaOptions { threads: args.threads, ..Default::default() };
    let envs = VecArena::new(cfg.clone(), args.envs, args.seed, opts)?;
    let config = args.zenoh.config()?;
    let outputs = Outputs::new(&config, wire::encode_output(envs.output(), &args.id, 0)?.len());
    let slots = if outputs.pool.is_some() {
        OutputSlots::create(&args.id, envs.output())
            .map_err(|e| tracing::warn!("no output slots ({e}); same-host clients get outputs over zenoh"))
            .ok()
    } else {
        None
    };
    let session = zenoh::open(config).wait().map_err(|e| anyhow::anyhow!("opening zenoh: {e}"))?;
    let base = format!("corral/v1/{}", args.id);
    let (tx, rx) = mpsc::channel::<Msg>();
    let tx_q = tx.clone();
    let _queryable = session
        .declare_queryable(format!("{base}/**"))
        .callback(move |q| {
            let _ = tx_q.send(Msg::Query(q));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the queryable: {e}"))?;
    let _act = session
        .declare_subscriber(format!("{base}/act"))
        .callback(move |s| {
            let _ = tx.send(Msg::Act(s));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the act subscriber: {e}"))?;
    let publisher = |suffix: &str, cc: CongestionControl| {
        session
            .declare_publisher(format!("{base}/{suffix}"))
            .congestion_control(cc)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the {suffix} publisher: {e}"))
    };
    let obs = publisher("obs", CongestionControl::Drop)?;
    let obs_stream = publisher("obs", CongestionControl::Block)?;
    let errors = publisher("errors", CongestionControl::Block)?;
    let ready = session
        .declare_publisher(format!("{base}/ready"))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the ready publisher: {e}"))?;
    let stats = publisher("stats", CongestionControl::Drop)?;
    let _token = session
        .liveliness()
        .declare_token(base.clone())
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;

    let mut server = Server {
        id: args.id.clone(),
        cfg: Arc::new(cfg),
        envs,
        reset_done: false,
        steps: 0,
        env_steps_since_stats: 0,
        obs,
        obs_stream,
        ready,
        errors,
        outputs,
        slots,
        pending_obs: None,
    };
    let endpoints = match &args.zenoh.zenoh_config {
        Some(p) => format!("config {}", p.display()),
        None => args.zenoh.listen.join(", "),
    };
    tracing::info!("serving {} x {} on {base}/** ({endpoints})", args.envs, server.cfg.id);
    eprintln!("corral-server: serving {} envs of {} as `{base}` on {endpoints}; Ctrl-C to stop", args.envs, server.cfg.id);
    let mut last_stats = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(Msg::Query(q)) => server.handle_query(q),
            Ok(Msg::Act(s)) => server.handle_act(s),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if last_stats.elapsed() >= STATS_PERIOD {
            let secs = last_stats.elapsed().as_secs_f64();
            let msg = serde_json::json!({
                "server": server.id,
                "steps": server.steps,
                "env_steps_per_s": server.env_steps_since_stats as f64 / secs,
            });
            let _ = stats.put(msg.to_string()).wait();
            server.env_steps_since_stats = 0;
            last_stats = Instant::now();
        }
    }
    eprintln!("corral-server: shutting down after {} steps", server.steps);
    drop(_token);
    session.close().wait().map_err(|e| anyhow::anyhow!("closing zenoh: {e}"))?;
    Ok(())
}
