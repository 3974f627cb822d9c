//! The lease of a served batch on loopback: one driver at a time, release, takeover, idle
//! timeout, liveliness, monitors and `status`.

use std::time::{Duration, Instant};

use corral_server::wire;
use corral_sim::{VecArena, VecArenaOptions};
use zenoh::Wait;

use crate::common::*;

fn local() -> VecArena {
    VecArena::new(cfg(), ENVS, SEED, VecArenaOptions { threads: Some(1), ..Default::default() }).expect("local")
}

/// Steps `local` with the action batch `payload`.
fn step_local(local: &mut VecArena, payload: &[u8]) {
    let a = wire::decode_actions(payload, &cfg(), ENVS).expect("decode");
    local.step([&a[0], &a[1], &a[2], &a[3]]).expect("local step");
}

/// Asks `key` until it is served (a bounded loop); the time it took.
fn until_served(s: &zenoh::Session, key: &str, within: Duration) -> Duration {
    let start = Instant::now();
    loop {
        match ask(s, key, Vec::new()) {
            Ok(_) => return start.elapsed(),
            Err(e) => assert!(start.elapsed() < within, "{key} still refused after {within:?}: {e}"),
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_second_client_is_refused_and_the_first_clients_outputs_are_those_of_a_lone_client() {
    let srv = serve("two");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let mut local = local();
    let reply = ask(&s, "corral/v1/two/reset?client=a", br#"{"seed": 5}"#.to_vec()).expect("a binds");
    local.reset(Some(SEED), None).expect("local reset");
    let expected = wire::encode_output(local.output(), "two", 1).expect("encode");
    assert_eq!(differences(&reply, &expected), Vec::<String>::new());
    for t in 0..12 {
        // B tries everything between A's steps: resets (with a seed and a mask) and steps.
        let tries: [(&str, Vec<u8>); 3] = [
            ("corral/v1/two/reset?client=b", br#"{"seed": 99}"#.to_vec()),
            ("corral/v1/two/reset?client=b", br#"{"mask": [true, false]}"#.to_vec()),
            ("corral/v1/two/step?client=b", actions(t + 100)),
        ];
        for (key, payload) in tries {
            let e = refusal(&s, key, payload);
            assert_eq!(e["lease"]["code"], "held", "{e}");
            assert_eq!(e["lease"]["driver"], "a", "{e}");
            let since = e["lease"]["since"].as_str().expect("since");
            let text = e["error"].as_str().expect("error");
            assert!(text.contains("driven by client \"a\"") && text.contains(since), "{text}");
        }
        let payload = actions(t);
        let reply = ask(&s, "corral/v1/two/step?client=a", payload.clone()).expect("a steps");
        step_local(&mut local, &payload);
        let expected = wire::encode_output(local.output(), "two", t as u64 + 2).expect("encode");
        assert_eq!(differences(&reply, &expected), Vec::<String>::new(), "step {t}: a's output differs from a lone client's");
    }
    // Streamed steps of B are refused too: the error goes to B's errors key, not to A's.
    let b_errors = s.declare_subscriber("corral/v1/two/errors/b").wait().expect("subscribe");
    let a_errors = s.declare_subscriber("corral/v1/two/errors/a").wait().expect("subscribe");
    let obs = s.declare_subscriber("corral/v1/two/obs").wait().expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    s.put("corral/v1/two/act", actions(200)).attachment("client=b").wait().expect("put");
    let sample = b_errors.recv_timeout(Duration::from_secs(10)).expect("recv").expect("b is told");
    let e: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).expect("JSON");
    assert_eq!((e["lease"]["code"].as_str(), e["lease"]["driver"].as_str()), (Some("held"), Some("a")), "{e}");
    let payload = actions(12);
    s.put("corral/v1/two/act", payload.clone()).attachment("client=a").wait().expect("put");
    let sample = obs.recv_timeout(Duration::from_secs(10)).expect("recv").expect("a's streamed step");
    step_local(&mut local, &payload);
    let expected = wire::encode_output(local.output(), "two", 14).expect("encode");
    assert_eq!(differences(&sample.payload().to_bytes(), &expected), Vec::<String>::new(), "b's act changed nothing");
    assert!(a_errors.try_recv().expect("recv").is_none(), "a got no error");
}

#[test]
fn status_and_spec_say_who_drives_since_when_and_the_timeout() {
    let srv = serve_with("status", &["--lease-timeout", "7.5"]);
    let s = client(&srv.endpoint);
    let spec = wait_ready(&s, &srv.id);
    assert_eq!(spec["lease"], serde_json::json!({"driver": null, "timeout_s": 7.5}));
    let st = ask_json(&s, "corral/v1/status/status");
    assert_eq!((st["server"].as_str(), st["envs"].as_u64(), st["steps"].as_u64()), (Some("status"), Some(ENVS as u64), Some(0)));
    assert!(st["lease"]["driver"].is_null(), "{st}");
    ask(&s, "corral/v1/status/reset?client=learner-1", Vec::new()).expect("reset");
    for t in 0..3 {
        ask(&s, "corral/v1/status/step?client=learner-1", actions(t)).expect("step");
    }
    let st = ask_json(&s, "corral/v1/status/status");
    let d = &st["lease"]["driver"];
    assert_eq!((d["client"].as_str(), d["steps"].as_u64(), d["expired"].as_bool()), (Some("learner-1"), Some(3), Some(false)), "{st}");
    assert_eq!((st["steps"].as_u64(), st["lease"]["timeout_s"].as_f64()), (Some(4), Some(7.5)), "{st}");
    assert!(d["since"].as_str().is_some_and(|t| t.ends_with('Z') && t.len() == 20), "{d}");
    let spec = ask_json(&s, "corral/v1/status/spec");
    assert_eq!(spec["lease"]["driver"]["client"], "learner-1");
}

#[test]
fn release_frees_the_lease_at_once() {
    let srv = serve("release");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    ask(&s, "corral/v1/release/reset?client=a", Vec::new()).expect("a binds");
    let r = ask_json(&s, "corral/v1/release/release?client=b");
    assert_eq!(r["released"], false, "only the driver releases: {r}");
    let r = ask_json(&s, "corral/v1/release/release?client=a");
    assert_eq!((r["released"].as_bool(), r["lease"]["driver"].is_null()), (Some(true), true), "{r}");
    ask(&s, "corral/v1/release/reset?client=b", Vec::new()).expect("b binds at once");
    let e = refusal(&s, "corral/v1/release/step?client=a", actions(0));
    assert_eq!((e["lease"]["code"].as_str(), e["lease"]["driver"].as_str()), (Some("held"), Some("b")), "{e}");
}

#[test]
fn takeover_binds_at_once_and_the_old_driver_is_told_on_its_next_step() {
    let srv = serve("takeover");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    ask(&s, "corral/v1/takeover/reset?client=old", Vec::new()).expect("old binds");
    ask(&s, "corral/v1/takeover/step?client=old", actions(0)).expect("old steps");
    ask(&s, "corral/v1/takeover/reset?client=new;takeover=true", Vec::new()).expect("new takes over");
    let e = refusal(&s, "corral/v1/takeover/step?client=old", actions(1));
    assert_eq!((e["lease"]["code"].as_str(), e["lease"]["ended"].as_str()), (Some("lost"), Some("taken_over")), "{e}");
    assert_eq!(e["lease"]["driver"], "new");
    assert!(e["error"].as_str().is_some_and(|t| t.contains("client \"new\" took it over")), "{e}");
    ask(&s, "corral/v1/takeover/step?client=new", actions(1)).expect("new steps");
    let st = ask_json(&s, "corral/v1/takeover/status");
    assert_eq!((st["lease"]["driver"]["client"].as_str(), st["lease"]["driver"]["steps"].as_u64()), (Some("new"), Some(1)));
}

#[test]
fn an_idle_driver_drives_on_until_another_client_resets_after_the_timeout() {
    let srv = serve_with("idle", &["--lease-timeout", "1"]);
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    ask(&s, "corral/v1/idle/reset?client=a", Vec::new()).expect("a binds");
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(ask_json(&s, "corral/v1/idle/status")["lease"]["driver"]["expired"], true);
    ask(&s, "corral/v1/idle/step?client=a", actions(0)).expect("nobody else asked: a drives on");
    let a_stepped = Instant::now();
    let took = until_served(&s, "corral/v1/idle/reset?client=b", Duration::from_secs(20));
    assert!(a_stepped.elapsed() >= Duration::from_secs(1), "b got the lease {took:?} after a's step, before the timeout");
    let e = refusal(&s, "corral/v1/idle/step?client=a", actions(1));
    assert_eq!((e["lease"]["code"].as_str(), e["lease"]["ended"].as_str()), (Some("lost"), Some("expired")), "{e}");
}

#[test]
fn a_lost_liveliness_token_frees_the_lease_without_waiting_for_the_timeout() {
    let srv = serve_with("alive", &["--lease-timeout", "600"]);
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let a = client(&srv.endpoint);
    let token = a.liveliness().declare_token("corral/v1/alive/client/a").wait().expect("token");
    ask(&a, "corral/v1/alive/reset?client=a", Vec::new()).expect("a binds");
    let e = refusal(&s, "corral/v1/alive/reset?client=b", Vec::new());
    assert_eq!(e["lease"]["driver"], "a");
    // Closing the session drops its token, as a killed process's broken link does.
    drop(token);
    a.close().wait().expect("close");
    until_served(&s, "corral/v1/alive/reset?client=b", Duration::from_secs(20));
    let st = ask_json(&s, "corral/v1/alive/status");
    assert_eq!(st["lease"]["driver"]["client"], "b");
    let e = refusal(&s, "corral/v1/alive/step?client=a", actions(0));
    assert_eq!((e["lease"]["code"].as_str(), e["lease"]["ended"].as_str()), (Some("lost"), Some("token_lost")), "{e}");
}

#[test]
fn a_monitor_receives_obs_throughout_refusals_and_a_takeover() {
    let srv = serve("watch");
    let s = client(&srv.endpoint);
    wait_ready(&s, &srv.id);
    let monitor = client(&srv.endpoint);
    let sub = monitor.declare_subscriber("corral/v1/watch/obs").wait().expect("subscribe");
    std::thread::sleep(Duration::from_millis(300));
    ask(&s, "corral/v1/watch/reset?client=a", Vec::new()).expect("reset");
    for t in 0..3 {
        ask(&s, "corral/v1/watch/step?client=a", actions(t)).expect("a steps");
        let _ = ask(&s, "corral/v1/watch/step?client=b", actions(t)).expect_err("b is refused");
    }
    ask(&s, "corral/v1/watch/reset?client=b;takeover=true", Vec::new()).expect("b takes over");
    ask(&s, "corral/v1/watch/step?client=b", actions(9)).expect("b steps");
    assert_eq!(obs_steps(&sub, 6), ["1", "2", "3", "4", "5", "6"], "every served output, none of the refused ones");
}
