//! `corral-server serve`: a `VecArena` served over Eclipse Zenoh.
//!
//! Key space (`<id>` = server id): queryables `corral/v1/<id>/spec`, `…/status`, `…/reset`,
//! `…/step`, `…/release` (one queryable on `corral/v1/<id>/**` dispatching on the last
//! segment, so unknown keys get an error reply), publishers `…/obs` (every step's output;
//! congestion control `Drop`, so slow monitors never stall query-driven stepping; streamed
//! steps publish with `Block`, as the streaming learner waits for them), `…/stats`
//! (throughput every 2 s) and `…/errors/<client>` (errors of that client's streamed
//! requests; `…/errors` for samples that name no valid client), subscriber `…/act`
//! (streaming mode: each complete action batch is stepped and its output published on
//! `…/obs`), `…/ready` (slot replies of streamed steps, see below), the liveliness token
//! `corral/v1/<id>`, and a liveliness subscriber on the clients' tokens
//! `corral/v1/<id>/client/<client>`.
//!
//! Requests: `spec` and `status` take no payload and reply JSON; `reset` takes an optional
//! JSON payload `{"seed": u64, "mask": [bool; envs]}`; `step` takes an action batch (see
//! [`crate::wire`]). `reset` and `step` reply with the batched output. Bad requests get an
//! error reply (`reply_err`, JSON `{"error": "..."}`) and leave the state as it was.
//!
//! One client drives at a time ([`crate::lease`]): `reset`, `step` and `…/act` samples name
//! their client with the parameter `client=<id>` (query parameter, or in the act sample's
//! attachment, e.g. `client=<id>;out=slot`). The first reset binds the lease to its client;
//! requests of other clients get an error reply whose JSON also holds `"lease": {"code":
//! "held", "driver", "since", ...}` and change nothing. The lease ends with a `release` query
//! (`release?client=<id>`, what `RemoteVecEnv.close()` sends), when the driver's liveliness
//! token disappears, or, once the driver has been idle for `--lease-timeout` seconds, when
//! another client resets. A reset with `takeover=true` takes the lease from any driver; the
//! old driver's next request gets `"code": "lost"`. Publications on `…/obs` and `…/ready`
//! carry the attachment `client=<id>` of the client they were served to (a streaming client
//! takes only its own). Monitors (`…/obs`, `…/stats`, `spec`,
//! `status`) need no lease. `status` replies `{"server", "envs", "steps", "lease": {"driver":
//! null | {"client", "since", "since_unix_s", "steps", "idle_s", "expired"}, "timeout_s"}}`;
//! the spec holds the same `"lease"` object as it was when the spec was asked.
//!
//! Same-host clients: unless shared memory is off (`--no-shm`), the server writes outputs
//! into the output slots of [`crate::slots`] on request and the spec describes them
//! (`"slots"`). A `reset` or `step` query with the parameter `out=slot` (or an `…/act`
//! sample with the attachment `out=slot`) gets the JSON `{"token", "slot", "step", "server",
//! "envs", "version"}` instead of the output; streamed steps publish it on `…/ready`. Other
//! replies and `…/obs` publications are allocated in a zenoh shared-memory pool, which zenoh
//! hands to same-host peers in place and sends to others as bytes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::Context;
use corral_sim::{ScenarioConfig, VecArena, VecArenaOptions};
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::query::{Parameters, Query};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

use crate::net::{self, ZenohArgs};
use crate::lease::{Claim, ClientId, Grant, Lease, LeaseError, Now};
use crate::outputs::Outputs;
use crate::request::{client_of, takeover_of, Out, Refusal};
use crate::slots::OutputSlots;
use crate::wire::{self, WireError};

/// Largest request payload accepted, in bytes.
pub const MAX_REQUEST_BYTES: usize = 64 << 20;
/// Seconds between two `…/stats` messages.
const STATS_PERIOD: Duration = Duration::from_secs(2);

/// Arguments of `serve`.
#[derive(clap::Args, Debug, Clone)]
#[command(after_help = "One client drives the arenas at a time. `reset`, `step` and `act` name their \
client (`client=<id>`); the first reset binds the lease to its client and other clients' requests get \
an error naming the driver. The lease ends on `release` (RemoteVecEnv.close()), when the driver's \
liveliness token corral/v1/<id>/client/<client> disappears, or after --lease-timeout seconds without a \
request from the driver once another client resets; a reset with `takeover=true` takes it at once. \
Monitors of …/obs and …/stats need no lease; `corral/v1/<id>/status` says who drives.")]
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
    /// Seconds the driving client may go without a request before another client's reset
    /// takes its lease (it keeps driving while nobody else asks).
    #[arg(long, value_name = "SECONDS", default_value = "30", value_parser = positive_seconds)]
    pub lease_timeout: Duration,
    /// Stream env `--foxglove-env` live to the Foxglove app over the SDK's WebSocket server at
    /// ADDR (default 127.0.0.1:8765, loopback; another address only when given). Frames are
    /// dropped rather than slowing the learner when the viewer falls behind.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = corral_record::DEFAULT_LIVE_ADDR)]
    pub foxglove: Option<std::net::SocketAddr>,
    /// The env the live view shows.
    #[arg(long, value_name = "K", default_value_t = 0, requires = "foxglove")]
    pub foxglove_env: usize,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// A positive, finite number of seconds.
fn positive_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("expected a positive number of seconds, got {s}"));
    }
    Duration::try_from_secs_f64(v).map_err(|e| format!("{s} seconds: {e}"))
}

enum Msg {
    Query(Query),
    Act(Sample),
    /// A change of a client's liveliness token `corral/v1/<id>/client/<client>`.
    Liveliness(Sample),
}

/// Served state: the arenas and the bookkeeping of requests.
struct Server {
    id: String,
    cfg: Arc<ScenarioConfig>,
    envs: VecArena,
    /// Who drives the arenas (only a reset binds it, so a driver has reset).
    lease: Lease,
    /// The session, for the per-client `…/errors/<client>` keys.
    session: zenoh::Session,
    /// Outputs served since start (resets and steps), as in `…/obs` and `…/stats`.
    steps: u64,
    env_steps_since_stats: u64,
    /// `…/obs` for query-driven steps: congestion control `Drop` (monitors never stall stepping).
    obs: zenoh::pubsub::Publisher<'static>,
    /// `…/obs` for streamed steps: congestion control `Block` (the learner waits for them).
    obs_stream: zenoh::pubsub::Publisher<'static>,
    /// `…/ready`: slot replies of streamed steps asked with `out=slot`.
    ready: zenoh::pubsub::Publisher<'static>,
    /// `…/errors`: errors of act samples that name no valid client.
    errors: zenoh::pubsub::Publisher<'static>,
    outputs: Outputs,
    /// Same-host output slots (absent when shared memory is off or the file failed).
    slots: Option<OutputSlots>,
    /// The last step's output for `…/obs` (`true`: on the streaming publisher) and the
    /// attachment naming its client, sent after the reply.
    pending_obs: Option<(bool, ZBytes, String)>,
    /// The live Foxglove view (`--foxglove`) and the env it shows.
    live: Option<(corral_record::EpisodeRecorder, usize)>,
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
            "lease": self.lease.status_json(Now::system()),
        })
        .to_string()
    }

    fn status_json(&self) -> String {
        serde_json::json!({
            "server": self.id,
            "envs": self.envs.num_envs(),
            "steps": self.steps,
            "lease": self.lease.status_json(Now::system()),
        })
        .to_string()
    }

    /// Checks `client`'s claim with the lease; the grant is committed once the arenas changed.
    fn claim(&self, client: &ClientId, claim: Claim) -> Result<(Grant, Now), LeaseError> {
        let now = Now::system();
        Ok((self.lease.check(client, claim, now)?, now))
    }

    /// Records a served request; says so when it moved the lease.
    fn commit(&mut self, client: &ClientId, claim: Claim, grant: Grant, now: Now) {
        if grant == Grant::Bind {
            match self.lease.driver() {
                Some(old) if old.client != *client => {
                    tracing::warn!("client {client} takes the lease from client {}", old.client)
                }
                _ => tracing::info!("client {client} drives"),
            }
        }
        self.lease.commit(client, claim, grant, now);
    }

    fn reset(&mut self, client: &ClientId, takeover: bool, payload: &[u8], out: Out) -> Result<ZBytes, Refusal> {
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Reset {
            seed: Option<u64>,
            mask: Option<Vec<bool>>,
        }
        let claim = Claim::Reset { takeover };
        let (grant, now) = self.claim(client, claim)?;
        let req: Reset = if payload.is_empty() {
            Reset { seed: None, mask: None }
        } else {
            serde_json::from_slice(payload).map_err(|e| WireError(format!("invalid reset request: {e}")))?
        };
        self.envs.reset(req.seed, req.mask.as_deref()).map_err(|e| WireError(e.to_string()))?;
        self.commit(client, claim, grant, now);
        Ok(self.finish_step(client, false, out)?)
    }

    /// Ends `client`'s lease at its request: `{"released": bool, "lease": {...}}`.
    fn release(&mut self, client: &ClientId) -> ZBytes {
        let released = self.lease.release(client);
        if released {
            tracing::info!("client {client} released the lease");
        }
        let reply = serde_json::json!({ "released": released, "lease": self.lease.status_json(Now::system()) });
        ZBytes::from(reply.to_string())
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

    fn step(&mut self, client: &ClientId, payload: &[u8], streamed: bool, out: Out) -> Result<ZBytes, Refusal> {
        let (grant, now) = self.claim(client, Claim::Step)?;
        let actions = wire::decode_actions(payload, &self.cfg, self.envs.num_envs())?;
        let t = Instant::now();
        self.envs
            .step([&actions[0], &actions[1], &actions[2], &actions[3]])
            .map_err(|e| WireError(e.to_string()))?;
        tracing::debug!("stepped {} envs in {:?}", self.envs.num_envs(), t.elapsed());
        self.commit(client, Claim::Step, grant, now);
        self.env_steps_since_stats += self.envs.num_envs() as u64;
        Ok(self.finish_step(client, streamed, out)?)
    }

    /// Writes the current output where `out` says and returns the reply: the encoded output,
    /// or for `Out::Slot` a JSON `{"token", "slot", "step", "server", "envs", "version"}` naming
    /// the slot it is in (streamed steps also publish it on `…/ready`). The output is queued
    /// for `…/obs` ([`Server::publish_obs`], after the reply) when a subscriber matches, and
    /// always for streamed steps that want it there. Publications carry the attachment
    /// `client=<id>` of the client served, so streaming clients take only their own outputs.
    fn finish_step(&mut self, client: &ClientId, streamed: bool, out: Out) -> Result<ZBytes, WireError> {
        self.steps += 1;
        if let Some((view, env)) = &mut self.live {
            // A failing view never stops serving: it is turned off with a warning.
            if let Err(e) = view.record_env(&self.envs, *env) {
                tracing::warn!("live view stopped: {e}");
                self.live = None;
            }
        }
        let attachment = format!("client={}", client.as_str());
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
            self.pending_obs = Some((must_publish, bytes.clone(), attachment.clone()));
        }
        match (slot_reply, encoded) {
            (Some(reply), _) => {
                if streamed {
                    if let Err(e) = self.ready.put(reply.clone()).attachment(attachment).wait() {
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
        if let Some((stream, bytes, attachment)) = self.pending_obs.take() {
            let publisher = if stream { &self.obs_stream } else { &self.obs };
            if let Err(e) = publisher.put(bytes).attachment(attachment).wait() {
                tracing::warn!("publishing on obs failed: {e}");
            }
        }
    }

    fn handle_query(&mut self, q: Query) {
        let key = q.key_expr().as_str().to_string();
        let op = key.rsplit('/').next().unwrap_or("").to_string();
        let started = Instant::now();
        let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let params = q.parameters();
        let out = self.destination(Out::parse(params.get("out")));
        let client = |what: &str| client_of(params, what).map_err(Refusal::from);
        let result: Result<ZBytes, Refusal> = if payload.len() > MAX_REQUEST_BYTES {
            Err(WireError(format!("request of {} bytes exceeds the limit of {MAX_REQUEST_BYTES} bytes", payload.len()))
                .into())
        } else {
            match op.as_str() {
                "spec" => Ok(ZBytes::from(self.spec_json())),
                "status" => Ok(ZBytes::from(self.status_json())),
                "reset" => client("a reset").and_then(|c| {
                    let takeover = takeover_of(params)?;
                    self.reset(&c, takeover, &payload, out?)
                }),
                "step" => client("a step").and_then(|c| self.step(&c, &payload, false, out?)),
                "release" => client("a release").map(|c| self.release(&c)),
                _ => Err(WireError(format!(
                    "unknown key `{key}`: this server answers spec, status, reset, step and release"
                ))
                .into()),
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
                tracing::info!("{key}: {}", e.error);
                q.reply_err(e.to_json()).wait()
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
        let text = match attachment.as_deref().map(std::str::from_utf8) {
            None => Ok(""),
            Some(Ok(t)) => Ok(t),
            Some(Err(_)) => Err(WireError("the act attachment must be text: client=<id>[;out=slot]".into())),
        };
        let params = Parameters::from(text.as_ref().copied().unwrap_or(""));
        let client = client_of(&params, "an act sample");
        let result: Result<(), Refusal> = match (text, &client) {
            (Err(e), _) => Err(e.into()),
            (_, Err(e)) => Err(e.clone().into()),
            _ if payload.len() > MAX_REQUEST_BYTES => {
                Err(WireError(format!("action batch of {} bytes exceeds the limit", payload.len())).into())
            }
            (_, Ok(c)) => self
                .destination(Out::parse(params.get("out")))
                .map_err(Refusal::from)
                .and_then(|out| self.step(c, &payload, true, out).map(|_| ())),
        };
        if let Err(e) = result {
            tracing::info!("act: {}", e.error);
            let sent = match &client {
                Ok(c) => self
                    .session
                    .put(net::key(&self.id, &format!("errors/{}", c.as_str())), e.to_json())
                    .congestion_control(CongestionControl::Block)
                    .wait(),
                Err(_) => self.errors.put(e.to_json()).wait(),
            };
            if let Err(e) = sent {
                tracing::warn!("publishing on errors failed: {e}");
            }
        }
        self.publish_obs();
    }

    /// A client's liveliness token disappeared: its lease, if it drove, ends at once.
    fn handle_liveliness(&mut self, sample: Sample) {
        if sample.kind() != SampleKind::Delete {
            return;
        }
        let key = sample.key_expr().as_str();
        let Some(client) = key.rsplit('/').next().and_then(|c| ClientId::parse(c).ok()) else { return };
        if self.lease.token_lost(&client, Now::system()) {
            tracing::warn!("client {client} lost its liveliness token: the lease is free");
        }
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
    let live = match args.foxglove {
        Some(addr) => {
            anyhow::ensure!(
                args.foxglove_env < args.envs,
                "--foxglove-env {} is out of range for --envs {}",
                args.foxglove_env,
                args.envs
            );
            if !addr.ip().is_loopback() {
                tracing::warn!("the live view listens on {addr}, reachable from other hosts");
            }
            let options = corral_record::RecorderOptions { drop_when_behind: true, ..Default::default() };
            let live = corral_record::LiveOptions { addr, speed: 0.0 };
            let view = corral_record::EpisodeRecorder::live(&cfg, options, live).context("starting the live view")?;
            eprintln!("corral-server: live view of env {} on {} (Foxglove: open connection)", args.foxglove_env, view.target());
            Some((view, args.foxglove_env))
        }
        None => None,
    };
    let config = args.zenoh.config()?;
    let outputs = Outputs::new(&config, wire::encode_output(envs.output(), &args.id, 0)?.len());
    let slots = if outputs.shared() {
        OutputSlots::create(&args.id, envs.output())
            .map_err(|e| tracing::warn!("no output slots ({e}); same-host clients get outputs over zenoh"))
            .ok()
    } else {
        None
    };
    let session = zenoh::open(config).wait().map_err(|e| anyhow::anyhow!("opening zenoh: {e}"))?;
    let base = net::server_key(&args.id);
    let (tx, rx) = mpsc::channel::<Msg>();
    let tx_q = tx.clone();
    let _queryable = session
        .declare_queryable(format!("{base}/**"))
        .callback(move |q| {
            let _ = tx_q.send(Msg::Query(q));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the queryable: {e}"))?;
    let tx_a = tx.clone();
    let _act = session
        .declare_subscriber(format!("{base}/act"))
        .callback(move |s| {
            let _ = tx_a.send(Msg::Act(s));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the act subscriber: {e}"))?;
    let _clients = session
        .liveliness()
        .declare_subscriber(format!("{base}/client/*"))
        .callback(move |s| {
            let _ = tx.send(Msg::Liveliness(s));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the liveliness subscriber: {e}"))?;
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
        lease: Lease::new(args.lease_timeout),
        session: session.clone(),
        steps: 0,
        env_steps_since_stats: 0,
        obs,
        obs_stream,
        ready,
        errors,
        outputs,
        slots,
        pending_obs: None,
        live,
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
            Ok(Msg::Liveliness(s)) => server.handle_liveliness(s),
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
