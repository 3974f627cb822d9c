//! `corral-server serve`: a `VecArena` served over Eclipse Zenoh.
//!
//! Key space (`<id>` = server id): queryables `corral/v1/<id>/spec`, `…/reset`, `…/step`
//! (one queryable on `corral/v1/<id>/**` dispatching on the last segment, so unknown keys
//! get an error reply), publishers `…/obs` (every step's output; congestion control
//! `Drop`, so slow monitors never stall query-driven stepping; streamed steps publish with
//! `Block`, as the streaming learner waits for them), `…/stats` (throughput every 2 s) and
//! `…/errors` (errors of streamed requests), subscriber `…/act` (streaming mode: each
//! complete action batch is stepped and its output published on `…/obs`), and the
//! liveliness token `corral/v1/<id>`.
//!
//! Requests: `spec` takes no payload and replies JSON; `reset` takes an optional JSON
//! payload `{"seed": u64, "mask": [bool; envs]}`; `step` takes an action batch (see
//! [`crate::wire`]). `reset` and `step` reply with the batched output. Bad requests get an
//! error reply (`reply_err`, JSON `{"error": "..."}`) and leave the state as it was.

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
use zenoh::Wait;

use crate::wire::{self, WireError};

/// Largest request payload accepted, in bytes.
pub const MAX_REQUEST_BYTES: usize = 64 << 20;
/// Zenoh endpoint the server listens on by default (loopback only).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7450";
/// Receive buffer per zenoh link in the default config, in bytes.
pub const RX_BUFFER_BYTES: usize = 16 << 20;
/// Seconds between two `…/stats` messages.
const STATS_PERIOD: Duration = Duration::from_secs(2);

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
}

impl ZenohArgs {
    /// The zenoh config: the file if given, else peer mode on the listen endpoints,
    /// multicast scouting off.
    pub fn config(&self) -> anyhow::Result<zenoh::Config> {
        if let Some(path) = &self.zenoh_config {
            return zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("zenoh config {}: {e}", path.display()));
        }
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v).map_err(|e| anyhow::anyhow!("zenoh config `{k}` = {v}: {e}"))
        };
        set(&mut c, "mode", "\"peer\"".into())?;
        set(&mut c, "listen/endpoints", serde_json::to_string(&self.listen)?)?;
        set(&mut c, "connect/endpoints", serde_json::to_string(&self.connect)?)?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "true".into())?;
        // PERF: step outputs are megabytes; a large receive buffer cuts the syscalls per message.
        set(&mut c, "transport/link/rx/buffer_size", RX_BUFFER_BYTES.to_string())?;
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
    errors: zenoh::pubsub::Publisher<'static>,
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
        })
        .to_string()
    }

    fn reset(&mut self, payload: &[u8]) -> Result<ZBytes, WireError> {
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
        self.finish_step(false)
    }

    fn step(&mut self, payload: &[u8], streamed: bool) -> Result<ZBytes, WireError> {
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
        self.finish_step(streamed)
    }

    /// Encodes the current output, publishes it on `…/obs` and returns it. Query-driven
    /// steps (`always = false`) skip the publication when no subscriber matches.
    fn finish_step(&mut self, always: bool) -> Result<ZBytes, WireError> {
        self.steps += 1;
        let bytes = ZBytes::from(wire::encode_output(self.envs.output(), &self.id, self.steps)?);
        // PERF: skip the publication when nobody listens; ZBytes clones share the buffer.
        // NOTE: streamed steps always publish, so a subscriber that the server has not yet
        // seen cannot miss the output it is waiting for.
        let publisher = if always { &self.obs_stream } else { &self.obs };
        let listening = always || publisher.matching_status().wait().map(|m| m.matching()).unwrap_or(true);
        if listening {
            if let Err(e) = publisher.put(bytes.clone()).wait() {
                tracing::warn!("publishing on obs failed: {e}");
            }
        }
        Ok(bytes)
    }

    fn handle_query(&mut self, q: Query) {
        let key = q.key_expr().as_str().to_string();
        let op = key.rsplit('/').next().unwrap_or("").to_string();
        let started = Instant::now();
        let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let result = if payload.len() > MAX_REQUEST_BYTES {
            Err(WireError(format!(
                "request of {} bytes exceeds the limit of {MAX_REQUEST_BYTES} bytes",
                payload.len()
            )))
        } else {
            match op.as_str() {
                "spec" => Ok(ZBytes::from(self.spec_json())),
                "reset" => self.reset(&payload),
                "step" => self.step(&payload, false),
                _ => Err(WireError(format!("unknown key `{key}`: this server answers spec, reset and step"))),
            }
        };
        let handled = started.elapsed();
        let sent = match result {
            Ok(bytes) => {
                let sent = q.reply(q.key_expr().clone(), bytes).wait();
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
    }

    fn handle_act(&mut self, sample: Sample) {
        let payload = sample.payload().to_bytes();
        let result = if payload.len() > MAX_REQUEST_BYTES {
            Err(WireError(format!("action batch of {} bytes exceeds the limit", payload.len())))
        } else {
            self.step(&payload, true).map(|_| ())
        };
        if let Err(e) = result {
            tracing::info!("act: {e}");
            let _ = self.errors.put(serde_json::json!({ "error": e.0 }).to_string()).wait();
        }
    }
}

/// Runs the server until Ctrl-C / SIGTERM.
pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let cfg = args.scenario.load()?;
    if args.id.is_empty() || args.id.contains(['/', '*', '$', '?', '#']) {
        anyhow::bail!("server id {:?} must be non-empty and free of / * $ ? #", args.id);
    }
    let opts = VecArenaOptions { threads: args.threads, ..Default::default() };
    let envs = VecArena::new(cfg.clone(), args.envs, args.seed, opts)?;
    let session = zenoh::open(args.zenoh.config()?).wait().map_err(|e| anyhow::anyhow!("opening zenoh: {e}"))?;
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
        errors,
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
