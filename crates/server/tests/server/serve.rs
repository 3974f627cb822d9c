//! The zenoh server end to end on loopback: round trips, parity, monitors, bad input, sockets.

use std::time::Duration;

use corral_server::wire;
use corral_sim::testing::repo_path;
use corral_sim::{RobotKind, VecArena, VecArenaOptions};
use safetensors::SafeTensors;
use zenoh::Wait;

use crate::common::*;

#[test]
fn spec_reset_step_round_trip_and_parity_with_in_process() {
    let srv = serve("roundtrip");
    let s = client(&srv.endpoint);
    let spec = wait_ready(&s, &srv.id);
    assert_eq!(spec["envs"], ENVS);
    assert_eq!(spec["version"], corral_sim::obs::LAYOUT_VERSION);
    assert_eq!(spec["spec"]["scenario"], "smoke-all_v1");

    let mut local = VecArena::new(cfg(), ENVS, SEED, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("local");
    let reply = ask(&s, "corral/v1/roundtrip/reset?client=t", br#"{"seed": 5}"#.to_vec()).expect("reset works");
    local.reset(Some(SEED), None).expect("local reset");
    let expected = wire::encode_output(local.output(), "roundtrip", 1).expect("encode");
    assert_eq!(differences(&reply, &expected), Vec::<String>::new(), "reset output differs from in-process");
    for t in 0..25 {
        let payload = actions(t);
        let reply = ask(&s, "corral/v1/roundtrip/step?client=t", payload.clone()).expect("step works");
        let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
        local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
        let expected = wire::encode_output(local.output(), "roundtrip", t as u64 + 2).expect("encode");
        assert_eq!(differences(&reply, &expected), Vec::<String>::new(), "step {t}: remote differs from in-process");
    }
    let last = ask(&s, "corral/v1/roundtrip/step?client=t", actions(0)).expect("step");
    let st = SafeTensors::deserialize(&last).expect("parses");
    assert_eq!(st.tensor("observer/grid").expect("grid").shape(), &[ENVS, 1, 24, 24]);
}

#[test]
fn every_bad_request_gets_an_error_and_the_server_keeps_serving() {
    let srv = serve("bad");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let step = "corral/v1/bad/step?client=t";
    let e = ask(&s, step, actions(0)).expect_err("step before reset");
    assert!(e.contains("step before reset"), "{e}");
    ask(&s, "corral/v1/bad/reset?client=t", Vec::new()).expect("reset with no payload");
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
    let e = ask(&s, "corral/v1/bad/reset?client=t", b"{\"sed\": 1}".to_vec()).expect_err("unknown field");
    assert!(e.contains("sed"), "{e}");
    let e = ask(&s, "corral/v1/bad/reset?client=t", b"{\"mask\": [true]}".to_vec()).expect_err("mask length");
    assert!(e.contains("mask"), "{e}");
    let e = ask(&s, "corral/v1/bad/teleport", Vec::new()).expect_err("unknown key");
    assert!(e.contains("unknown key"), "{e}");
    let e = ask(&s, "corral/v1/bad/reset", Vec::new()).expect_err("no client id");
    assert!(e.contains("must name its client"), "{e}");
    let e = ask(&s, "corral/v1/bad/step?client=a*b", actions(1)).expect_err("bad client id");
    assert!(e.contains("client id"), "{e}");
    let e = ask(&s, "corral/v1/bad/reset?client=t;takeover=maybe", Vec::new()).expect_err("bad takeover");
    assert!(e.contains("expected true or false"), "{e}");
    let errors = s.declare_subscriber("corral/v1/bad/errors").wait().expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    s.put("corral/v1/bad/act", actions(1)).wait().expect("put");
    let sample = errors.recv_timeout(Duration::from_secs(10)).expect("recv").expect("an error for the anonymous act");
    let e = sample.payload().try_to_string().expect("text").into_owned();
    assert!(e.contains("an act sample must name its client"), "{e}");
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
    ask(&s, "corral/v1/monitor/reset?client=t", Vec::new()).expect("reset");
    ask(&s, "corral/v1/monitor/step?client=t", actions(0)).expect("step");
    let seen = obs_steps(&sub, 2);
    assert_eq!(seen, vec!["1".to_string(), "2".to_string()], "monitor saw the reset and the step");
    // Streaming: publish an action batch on …/act; the output arrives on …/obs.
    s.put("corral/v1/monitor/act", actions(1)).attachment("client=t").wait().expect("put");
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
    let reply = ask(&s, "corral/v1/slots/reset?client=t;out=slot", br#"{"seed": 5}"#.to_vec()).expect("reset to a slot");
    let msg: serde_json::Value = serde_json::from_slice(&reply).expect("slot reply is JSON");
    assert_eq!((msg["step"].as_u64(), msg["token"].as_str()), (Some(1), Some(token.as_str())));
    local.reset(Some(SEED), None).expect("local reset");
    let slot = msg["slot"].as_u64().expect("slot") as usize;
    assert!(SlotFile::read(&info).slot(slot) == local_data(&local).as_slice(), "reset output differs");
    for t in 0..6 {
        let payload = actions(t);
        let reply = ask(&s, "corral/v1/slots/step?client=t;out=slot", payload.clone()).expect("step to a slot");
        let msg: serde_json::Value = serde_json::from_slice(&reply).expect("JSON");
        let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
        local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
        let slot = msg["slot"].as_u64().expect("slot") as usize;
        assert!(SlotFile::read(&info).slot(slot) == local_data(&local).as_slice(), "step {t}: slot differs");
    }
    // A request without out=slot still gets the whole output in the reply.
    let payload = actions(9);
    let full = ask(&s, "corral/v1/slots/step?client=t", payload.clone()).expect("step");
    let a = wire::decode_actions(&payload, &cfg(), ENVS).expect("decode");
    local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
    // The reset and six steps came before: this is batched step 8.
    let expected = wire::encode_output(local.output(), "slots", 8).expect("encode");
    assert_eq!(differences(&full, &expected), Vec::<String>::new());

    // Streaming to slots: the slot reply arrives on …/ready.
    let ready = s.declare_subscriber("corral/v1/slots/ready").wait().expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    let payload = actions(10);
    s.put("corral/v1/slots/act", payload.clone()).attachment("client=t;out=slot").wait().expect("put");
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
    let e = ask(&s, "corral/v1/noshm/reset?client=t;out=slot", Vec::new()).expect_err("no slots");
    assert!(e.contains("no output slots"), "{e}");
    let e = ask(&s, "corral/v1/noshm/step?client=t", actions(0)).expect_err("the refused reset left no trace");
    assert!(e.contains("step before reset"), "{e}");
    ask(&s, "corral/v1/noshm/reset?client=t", Vec::new()).expect("reset");
    let e = ask(&s, "corral/v1/noshm/step?client=t;out=slot", actions(0)).expect_err("no slots");
    assert!(e.contains("no output slots"), "{e}");
    let e = ask(&s, "corral/v1/noshm/step?client=t;out=teleport", actions(0)).expect_err("bad destination");
    assert!(e.contains("unknown output destination"), "{e}");
    ask(&s, "corral/v1/noshm/step?client=t", actions(0)).expect("a plain step still works");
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
