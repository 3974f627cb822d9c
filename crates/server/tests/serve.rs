//! The zenoh server end to end on loopback: round trips, parity, monitors, bad input, sockets.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use corral_server::wire;
use corral_sim::{RobotKind, ScenarioConfig, VecArena, VecArenaOptions};
use safetensors::SafeTensors;
use zenoh::Wait;
use corral_sim::testing::repo_path;


fn scenario() -> String {
    repo_path("scenarios/smoke-all.toml")
}
const ENVS: usize = 2;
const SEED: u64 = 5;

/// A server process on a free loopback port, killed on drop.
struct Served {
    child: Child,
    endpoint: String,
    id: String,
}

impl Drop for Served {
    fn drop(&mut self) {
        stop(&mut self.child);
    }
}

/// SIGTERM (so the server removes its slot file), then SIGKILL if it is still up after 5 s.
fn stop(child: &mut Child) {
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

fn serve(id: &str) -> Served {
    serve_with(id, &[])
}

fn serve_with(id: &str, extra: &[&str]) -> Served {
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

fn client(endpoint: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").expect("mode");
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).expect("connect");
    c.insert_json5("listen/endpoints", "[]").expect("listen");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    zenoh::open(c).wait().expect("client session")
}

/// `Ok(payload)` or `Err(error text)` of a query; panics on time-out.
fn ask(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> Result<Vec<u8>, String> {
    let replies = s.get(key).payload(payload).timeout(Duration::from_secs(10)).wait().expect("get");
    let reply = replies.recv().unwrap_or_else(|_| panic!("no reply on {key}"));
    match reply.result() {
        Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
        Err(e) => Err(e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default()),
    }
}

fn wait_ready(s: &zenoh::Session, id: &str) -> serde_json::Value {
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
fn differences(a: &[u8], b: &[u8]) -> Vec<String> {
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

fn cfg() -> ScenarioConfig {
    ScenarioConfig::from_file(scenario()).expect("scenario")
}

fn actions(step: usize) -> Vec<u8> {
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

#[test]
fn spec_reset_step_round_trip_and_parity_with_in_process() {
    let srv = serve("roundtrip");
    let s = client(&srv.endpoint);
    let spec = wait_ready(&s, &srv.id);
    assert_eq!(spec["envs"], ENVS);
    assert_eq!(spec["version"], corral_sim::obs::LAYOUT_VERSION);
    assert_eq!(spec["spec"]["scenario"], "smoke-all_v1");

    let mut local = VecArena::new(cfg(), ENVS, SEED, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("local");
    let reply = ask(&s, "corral/v1/roundtrip/reset", br#"{"seed": 5}"#.to_vec()).expect("reset works");
    local.reset(Some(SEED), None).expect("local reset");
    let expected = wire::encode_output(local.output(), "roundtrip", 1).expect("encode");
    assert_eq!(differences(&reply, &expected), Vec::<String>::new(), "reset output differs from in-process");
    for t in 0..25 {
        let payload = actions(t);
        let reply = ask(&s, "corral/v1/roundtrip/step", payload.clone()).expect("step works");
        let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
        local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
        let expected = wire::encode_output(local.output(), "roundtrip", t as u64 + 2).expect("encode");
        assert_eq!(differences(&reply, &expected), Vec::<String>::new(), "step {t}: remote differs from in-process");
    }
    let last = ask(&s, "corral/v1/roundtrip/step", actions(0)).expect("step");
    let st = SafeTensors::deserialize(&last).expect("parses");
    assert_eq!(st.tensor("observer/grid").expect("grid").shape(), &[ENVS, 1, 24, 24]);
}

#[test]
fn every_bad_request_gets_an_error_and_the_server_keeps_serving() {
    let srv = serve("bad");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let step = "corral/v1/bad/step";
    let e = ask(&s, step, actions(0)).expect_err("step before reset");
    assert!(e.contains("step before reset"), "{e}");
    ask(&s, "corral/v1/bad/reset", Vec::new()).expect("reset with no payload");
    let good = ask(&s, step, actions(1)).expect("good step");

    let mut cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("garbage", b"not a tensor at all".to_vec(), "invalid safetensors"),
        ("truncated", actions(2)[..40].to_vec(), "invalid safetensors"),
        ("empty", Vec::new(), "invalid safetensors"),
    ];
    let c = cfg();
    let wrong_shape = wire::encode_actions(&[
        (RobotKind::Catcher, vec![ENVS, 2, 3], vec![0.0; ENVS * 6]),
        (RobotKind::Observer, vec![ENVS, 1, 3], vec![0.0; ENVS * 3]),
        (RobotKind::Communication, vec![ENVS, 1, 2], vec![0.0; ENVS * 2]),
        (RobotKind::Runner, vec![ENVS, 1, 2], vec![0.0; ENVS * 2]),
    ])
    .expect("encode");
    cases.push(("shape", wrong_shape, "expected shape [2, 2, 2]"));
    let mut nan = vec![0.0f32; ENVS * 2 * 2];
    nan[3] = f32::NAN;
    let with_nan = wire::encode_actions(&[
        (RobotKind::Catcher, vec![ENVS, 2, 2], nan),
        (RobotKind::Observer, vec![ENVS, 1, 3], vec![0.0; ENVS * 3]),
        (RobotKind::Communication, vec![ENVS, 1, 2], vec![0.0; ENVS * 2]),
        (RobotKind::Runner, vec![ENVS, 1, 2], vec![0.0; ENVS * 2]),
    ])
    .expect("encode");
    cases.push(("nan", with_nan, "non-finite"));
    let missing = wire::encode_actions(&[(RobotKind::Catcher, vec![ENVS, 2, 2], vec![0.0; ENVS * 4])]).expect("encode");
    cases.push(("missing kind", missing, "missing"));
    assert_eq!(c.robots.count(RobotKind::Catcher), 2);
    for (what, payload, want) in cases {
        let e = ask(&s, step, payload).expect_err(what);
        assert!(e.contains(want), "{what}: {e}");
    }
    let e = ask(&s, "corral/v1/bad/reset", b"{\"sed\": 1}".to_vec()).expect_err("unknown field");
    assert!(e.contains("sed"), "{e}");
    let e = ask(&s, "corral/v1/bad/reset", b"{\"mask\": [true]}".to_vec()).expect_err("mask length");
    assert!(e.contains("mask"), "{e}");
    let e = ask(&s, "corral/v1/bad/teleport", Vec::new()).expect_err("unknown key");
    assert!(e.contains("unknown key"), "{e}");
    let e = ask(&s, step, vec![0u8; corral_server::serve::MAX_REQUEST_BYTES + 1]).expect_err("too big");
    assert!(e.contains("exceeds the limit"), "{e}");

    // A client that sends a request and vanishes before the reply.
    {
        let gone = client(&srv.endpoint);
        let _ = gone.get(step).payload(actions(3)).timeout(Duration::from_millis(1)).wait();
        gone.close().wait().expect("close");
    }
    let after = ask(&s, step, actions(1)).expect("the server still serves");
    let st = SafeTensors::deserialize(&after).expect("parses");
    assert_eq!(st.tensor("catcher/state").expect("state").shape(), SafeTensors::deserialize(&good).expect("p").tensor("catcher/state").expect("s").shape());
}

#[test]
fn monitor_subscribed_to_obs_receives_steps_and_streaming_steps() {
    let srv = serve("monitor");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let sub = s.declare_subscriber("corral/v1/monitor/obs").wait().expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    ask(&s, "corral/v1/monitor/reset", Vec::new()).expect("reset");
    ask(&s, "corral/v1/monitor/step", actions(0)).expect("step");
    let mut seen = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while seen.len() < 2 && Instant::now() < deadline {
        if let Ok(Some(sample)) = sub.recv_timeout(Duration::from_millis(200)) {
            let bytes = sample.payload().to_bytes();
            let (_, meta) = SafeTensors::read_metadata(&bytes).expect("header");
            seen.push(meta.metadata().clone().unwrap_or_default()["step"].clone());
        }
    }
    assert_eq!(seen, vec!["1".to_string(), "2".to_string()], "monitor saw the reset and the step");
    // Streaming: publish an action batch on …/act; the output arrives on …/obs.
    s.put("corral/v1/monitor/act", actions(1)).wait().expect("put");
    let sample = sub.recv_timeout(Duration::from_secs(10)).expect("recv").expect("a streamed step");
    let bytes = sample.payload().to_bytes();
    let (_, meta) = SafeTensors::read_metadata(&bytes).expect("header");
    assert_eq!(meta.metadata().clone().unwrap_or_default()["step"], "3");
}

/// Local addresses of the listening TCP sockets of process `pid`.
fn listening_addresses(pid: u32) -> Vec<String> {
    let mut inodes = Vec::new();
    for fd in std::fs::read_dir(format!("/proc/{pid}/fd")).expect("fds").flatten() {
        if let Ok(link) = std::fs::read_link(fd.path()) {
            let l = link.to_string_lossy().to_string();
            if let Some(i) = l.strip_prefix("socket:[").and_then(|s| s.strip_suffix(']')) {
                inodes.push(i.to_string());
            }
        }
    }
    let mut out = Vec::new();
    for table in ["/proc/net/tcp", "/proc/net/tcp6", "/proc/net/udp", "/proc/net/udp6"] {
        let Ok(text) = std::fs::read_to_string(table) else { continue };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let listening = table.contains("udp") || f[3] == "0A";
            if f.len() > 9 && listening && inodes.iter().any(|i| i == f[9]) {
                out.push(format!("{table} {}", f[1]));
            }
        }
    }
    out
}

#[test]
fn default_server_opens_no_socket_outside_loopback() {
    let srv = serve("sockets");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let addrs = listening_addresses(srv.child.id());
    assert!(!addrs.is_empty(), "the server listens somewhere");
    for a in &addrs {
        let local = a.split_whitespace().nth(1).unwrap_or("");
        let ip = local.split(':').next().unwrap_or("");
        // 127.0.0.1 as /proc/net/tcp prints it, or ::1 in tcp6.
        let loopback = ip == "0100007F" || ip == "00000000000000000000000001000000";
        assert!(loopback, "socket outside loopback: {a}");
    }
}

#[test]
fn shipped_zenoh_configs_parse() {
    let dir = repo_path("deploy/zenoh");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).expect("deploy/zenoh exists").flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|e| e == "json5") {
            zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "found {n} configs");
}

/// The slot file a spec describes, and a reader of slot `k`'s tensor `name` from it.
struct SlotFile {
    bytes: Vec<u8>,
    info: serde_json::Value,
}

impl SlotFile {
    fn read(info: &serde_json::Value) -> SlotFile {
        let path = info["path"].as_str().expect("slots.path");
        SlotFile { bytes: std::fs::read(path).expect("the slot file is readable"), info: info.clone() }
    }

    /// The data section of slot `k` (as many bytes as the layout covers).
    fn slot(&self, k: usize) -> &[u8] {
        let base = self.info["header_bytes"].as_u64().expect("header_bytes") as usize;
        let size = self.info["slot_bytes"].as_u64().expect("slot_bytes") as usize;
        let len = self.info["layout"]
            .as_object()
            .expect("layout")
            .values()
            .map(|t| t["data_offsets"][1].as_u64().expect("offset") as usize)
            .max()
            .expect("tensors");
        &self.bytes[base + k * size..base + k * size + len]
    }
}

fn local_data(local: &VecArena) -> Vec<u8> {
    let (_, len) = wire::output_layout(local.output());
    let mut data = vec![0u8; len];
    wire::write_output_data(local.output(), &mut data).expect("fits");
    data
}

#[test]
fn output_slots_hold_the_in_process_outputs_bit_for_bit() {
    let srv = serve("slots");
    let s = client(&srv.endpoint);
    let spec = wait_ready(&s, &srv.id);
    let info = spec["slots"].clone();
    assert!(info.is_object(), "a default server offers output slots: {spec}");
    let file = SlotFile::read(&info);
    let token: String = file.bytes[..16].iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(info["token"], token, "the file starts with the spec's token");
    let mode = std::fs::metadata(info["path"].as_str().expect("path")).expect("stat");
    assert_eq!(std::os::unix::fs::PermissionsExt::mode(&mode.permissions()) & 0o777, 0o600, "only the user reads it");

    let mut local = VecArena::new(cfg(), ENVS, SEED, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("local");
    assert_eq!(info["layout"], wire::output_layout(local.output()).0);
    let reply = ask(&s, "corral/v1/slots/reset?out=slot", br#"{"seed": 5}"#.to_vec()).expect("reset to a slot");
    let msg: serde_json::Value = serde_json::from_slice(&reply).expect("slot reply is JSON");
    assert_eq!((msg["step"].as_u64(), msg["token"].as_str()), (Some(1), Some(token.as_str())));
    local.reset(Some(SEED), None).expect("local reset");
    let slot = msg["slot"].as_u64().expect("slot") as usize;
    assert!(SlotFile::read(&info).slot(slot) == local_data(&local).as_slice(), "reset output differs");
    for t in 0..6 {
        let payload = actions(t);
        let reply = ask(&s, "corral/v1/slots/step?out=slot", payload.clone()).expect("step to a slot");
        let msg: serde_json::Value = serde_json::from_slice(&reply).expect("JSON");
        let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
        local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
        let slot = msg["slot"].as_u64().expect("slot") as usize;
        assert!(SlotFile::read(&info).slot(slot) == local_data(&local).as_slice(), "step {t}: slot differs");
    }
    // A request without out=slot still gets the whole output in the reply.
    let payload = actions(9);
    let full = ask(&s, "corral/v1/slots/step", payload.clone()).expect("step");
    let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
    local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
    // The reset and six steps came before: this is batched step 8.
    let expected = wire::encode_output(local.output(), "slots", 8).expect("encode");
    assert_eq!(differences(&full, &expected), Vec::<String>::new());

    // Streaming to slots: the slot reply arrives on …/ready.
    let ready = s.declare_subscriber("corral/v1/slots/ready").wait().expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    let payload = actions(10);
    s.put("corral/v1/slots/act", payload.clone()).attachment("out=slot").wait().expect("put");
    let sample = ready.recv_timeout(Duration::from_secs(10)).expect("recv").expect("a ready message");
    let msg: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).expect("JSON");
    let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
    local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
    let slot = msg["slot"].as_u64().expect("slot") as usize;
    assert!(SlotFile::read(&info).slot(slot) == local_data(&local).as_slice(), "streamed slot differs");
}

#[test]
fn a_server_without_shared_memory_has_no_slots_and_says_so() {
    let srv = serve_with("noshm", &["--no-shm"]);
    let s = client(&srv.endpoint);
    let spec = wait_ready(&s, &srv.id);
    assert!(spec["slots"].is_null(), "{}", spec["slots"]);
    let e = ask(&s, "corral/v1/noshm/reset?out=slot", Vec::new()).expect_err("no slots");
    assert!(e.contains("no output slots"), "{e}");
    let e = ask(&s, "corral/v1/noshm/step", actions(0)).expect_err("the refused reset left no trace");
    assert!(e.contains("step before reset"), "{e}");
    ask(&s, "corral/v1/noshm/reset", Vec::new()).expect("reset");
    let e = ask(&s, "corral/v1/noshm/step?out=slot", actions(0)).expect_err("no slots");
    assert!(e.contains("no output slots"), "{e}");
    let e = ask(&s, "corral/v1/noshm/step?out=teleport", actions(0)).expect_err("bad destination");
    assert!(e.contains("unknown output destination"), "{e}");
    ask(&s, "corral/v1/noshm/step", actions(0)).expect("a plain step still works");
}

#[test]
fn slot_files_are_removed_on_shutdown_and_stale_ones_at_start() {
    // A file as a killed server would leave it (pid 4194305 is above Linux's largest pid).
    let stale = std::path::Path::new("/dev/shm").join("corral-slots-4194305-ghost-0000");
    if std::path::Path::new("/dev/shm").is_dir() {
        std::fs::write(&stale, b"left behind").expect("write a stale file");
    }
    let mut srv = serve("cleanup");
    let s = client(&srv.endpoint);
    let spec = wait_ready(&s, &srv.id);
    let path = std::path::PathBuf::from(spec["slots"]["path"].as_str().expect("path"));
    assert!(path.exists());
    assert!(!stale.exists(), "the stale slot file of a dead server is removed at start");
    stop(&mut srv.child);
    assert!(!path.exists(), "{} is removed on SIGTERM", path.display());
}
