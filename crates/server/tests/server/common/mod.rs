//! Helpers of the server's integration tests: a server process on a free loopback port, a
//! client session, queries, and the in-process reference.

#![allow(dead_code)] // NOTE: not every helper is used by every module.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use corral_server::wire;
use corral_sim::testing::repo_path;
use corral_sim::{RobotKind, ScenarioConfig};
use safetensors::SafeTensors;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;
use zenoh::Wait;

pub fn scenario() -> String {
    repo_path("scenarios/smoke-all.toml")
}
pub const ENVS: usize = 2;
pub const SEED: u64 = 5;

/// A server process on a free loopback port, killed on drop.
pub struct Served {
    pub child: Child,
    pub endpoint: String,
    pub id: String,
}

impl Drop for Served {
    fn drop(&mut self) {
        stop(&mut self.child);
    }
}

/// SIGTERM (so the server removes its slot file), then SIGKILL if it is still up after 5 s.
pub fn stop(child: &mut Child) {
    let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
}

pub fn serve(id: &str) -> Served {
    serve_with(id, &[])
}

pub fn serve_with(id: &str, extra: &[&str]) -> Served {
    let port = TcpListener::bind("127.0.0.1:0").expect("free port").local_addr().expect("addr").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let child = Command::new(env!("CARGO_BIN_EXE_corral-server"))
        .args(["serve", "--scenario", &scenario(), "--envs", &ENVS.to_string(), "--seed", &SEED.to_string()])
        .args(["--id", id, "--listen", &endpoint, "--threads", "1"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("server starts");
    Served { child, endpoint, id: id.to_string() }
}

pub fn client(endpoint: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").expect("mode");
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).expect("connect");
    c.insert_json5("listen/endpoints", "[]").expect("listen");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    zenoh::open(c).wait().expect("client session")
}

/// `Ok(payload)` or `Err(error text)` of a query; panics on time-out.
pub fn ask(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> Result<Vec<u8>, String> {
    let replies = s.get(key).payload(payload).timeout(Duration::from_secs(10)).wait().expect("get");
    let reply = replies.recv().unwrap_or_else(|_| panic!("no reply on {key}"));
    match reply.result() {
        Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
        Err(e) => Err(e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default()),
    }
}

pub fn wait_ready(s: &zenoh::Session, id: &str) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let replies = s.get(format!("corral/v1/{id}/spec")).timeout(Duration::from_secs(1)).wait().expect("get");
        if let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                return serde_json::from_slice(&sample.payload().to_bytes()).expect("spec is JSON");
            }
        }
        assert!(start.elapsed() < Duration::from_secs(30), "server {id} did not come up");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Names of the tensors (and header fields) that differ between two encoded outputs.
pub fn differences(a: &[u8], b: &[u8]) -> Vec<String> {
    let (ta, tb) = (SafeTensors::deserialize(a).expect("a parses"), SafeTensors::deserialize(b).expect("b parses"));
    let mut out: Vec<String> = ta
        .names()
        .into_iter()
        .filter(|n| tb.tensor(n).map(|t| t.data() != ta.tensor(n).expect("a").data()).unwrap_or(true))
        .map(str::to_string)
        .collect();
    let meta = |x: &[u8]| SafeTensors::read_metadata(x).expect("header").1.metadata().clone();
    if meta(a) != meta(b) {
        out.push(format!("header {:?} vs {:?}", meta(a), meta(b)));
    }
    out
}

pub fn cfg() -> ScenarioConfig {
    ScenarioConfig::from_file(scenario()).expect("scenario")
}

pub fn actions(step: usize) -> Vec<u8> {
    let cfg = cfg();
    let batch: Vec<_> = RobotKind::ALL
        .iter()
        .filter(|k| cfg.robots.count(**k) > 0)
        .map(|&k| {
            let shape = vec![ENVS, cfg.robots.count(k), k.act_dim()];
            let n: usize = shape.iter().product();
            let data = (0..n).map(|i| (((i * 7 + step * 3) % 17) as f32 / 8.0) - 1.0).collect();
            (k, shape, data)
        })
        .collect();
    wire::encode_actions(&batch).expect("encodes")
}

/// The JSON of a query's error reply; panics when the query succeeds.
pub fn refusal(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> serde_json::Value {
    match ask(s, key, payload) {
        Ok(_) => panic!("{key} was served, expected a refusal"),
        Err(text) => serde_json::from_str(&text).unwrap_or_else(|e| panic!("{key}: error reply {text:?} is not JSON: {e}")),
    }
}

/// The JSON reply of a query that succeeds.
pub fn ask_json(s: &zenoh::Session, key: &str) -> serde_json::Value {
    let reply = ask(s, key, Vec::new()).unwrap_or_else(|e| panic!("{key}: {e}"));
    serde_json::from_slice(&reply).expect("reply is JSON")
}

/// The `step` metadata of the next `n` outputs an `…/obs` subscription receives (fewer if
/// they do not come within 10 s).
pub fn obs_steps(sub: &FifoChannelHandler<Sample>, n: usize) -> Vec<String> {
    let mut seen = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while seen.len() < n && Instant::now() < deadline {
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(200)) {
            let bytes = sample.payload().to_bytes();
            let (_, meta) = SafeTensors::read_metadata(&bytes).expect("header");
            seen.push(meta.metadata().clone().unwrap_or_default()["step"].clone());
        }
    }
    seen
}
