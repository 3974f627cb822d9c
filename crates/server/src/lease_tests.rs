//! Unit tests of the lease rules, on a clock the tests move by hand.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use super::*;

const TIMEOUT: Duration = Duration::from_secs(30);
const RESET: Claim = Claim::Reset { takeover: false };
const TAKEOVER: Claim = Claim::Reset { takeover: true };

/// A hand-moved clock: `at(s)` is `s` seconds after a fixed start.
struct Clock {
    mono: Instant,
    wall: SystemTime,
}

impl Clock {
    fn new() -> Clock {
        // 2026-12-15T20:00:00Z
        Clock { mono: Instant::now(), wall: UNIX_EPOCH + Duration::from_secs(1_797_364_800) }
    }

    fn at(&self, s: f64) -> Now {
        let d = Duration::from_secs_f64(s);
        Now { mono: self.mono + d, wall: self.wall + d }
    }
}

fn id(s: &str) -> ClientId {
    ClientId::parse(s).expect("valid id")
}

/// Checks and, when granted, commits (what the server does for a request that is served).
fn ask(lease: &mut Lease, client: &ClientId, claim: Claim, now: Now) -> Result<Grant, LeaseError> {
    let grant = lease.check(client, claim, now)?;
    lease.commit(client, claim, grant.clone(), now);
    Ok(grant)
}

#[test]
fn first_reset_binds_and_other_clients_are_refused_with_the_driver_named() {
    let clock = Clock::new();
    let (a, b) = (id("a"), id("b"));
    let mut lease = Lease::new(TIMEOUT);
    assert_eq!(ask(&mut lease, &a, RESET, clock.at(0.0)), Ok(Grant::Bind));
    assert_eq!(ask(&mut lease, &a, Claim::Step, clock.at(1.0)), Ok(Grant::Drive));
    for claim in [RESET, Claim::Step] {
        let e = lease.check(&b, claim, clock.at(2.0)).expect_err("b is refused");
        let LeaseError::Held { driver, .. } = &e else { panic!("{e:?}") };
        assert_eq!(driver.client, a);
        let text = e.to_string();
        assert!(text.contains("\"a\"") && text.contains("2026-12-15T20:00:00Z"), "{text}");
        let json = e.to_json().expect("lease json");
        assert_eq!((json["code"].as_str(), json["driver"].as_str()), (Some("held"), Some("a")));
    }
    assert_eq!(lease.driver().map(|d| (d.client.clone(), d.steps)), Some((a, 1)), "refusals change nothing");
}

#[test]
fn a_step_without_a_lease_is_refused_even_on_a_free_server() {
    let clock = Clock::new();
    let mut lease = Lease::new(TIMEOUT);
    let e = lease.check(&id("a"), Claim::Step, clock.at(0.0)).expect_err("no reset yet");
    assert!(matches!(e, LeaseError::NotDriving(_)) && e.to_string().starts_with("step before reset"), "{e}");
    ask(&mut lease, &id("a"), RESET, clock.at(0.0)).expect("bind");
    assert!(lease.release(&id("a")));
    assert!(matches!(lease.check(&id("b"), Claim::Step, clock.at(1.0)), Err(LeaseError::NotDriving(_))));
    assert!(matches!(lease.check(&id("a"), Claim::Step, clock.at(1.0)), Err(LeaseError::NotDriving(_))));
}

#[test]
fn release_frees_the_lease_for_the_next_reset() {
    let clock = Clock::new();
    let mut lease = Lease::new(TIMEOUT);
    ask(&mut lease, &id("a"), RESET, clock.at(0.0)).expect("bind");
    assert!(!lease.release(&id("b")), "only the driver releases");
    assert!(lease.driver().is_some());
    assert!(lease.release(&id("a")));
    assert!(lease.driver().is_none());
    assert_eq!(ask(&mut lease, &id("b"), RESET, clock.at(0.5)), Ok(Grant::Bind));
}

#[test]
fn an_idle_driver_keeps_its_lease_until_another_client_resets_after_the_timeout() {
    let clock = Clock::new();
    let (a, b) = (id("a"), id("b"));
    let mut lease = Lease::new(TIMEOUT);
    ask(&mut lease, &a, RESET, clock.at(0.0)).expect("bind");
    ask(&mut lease, &a, Claim::Step, clock.at(10.0)).expect("step");
    assert!(matches!(lease.check(&b, RESET, clock.at(39.9)), Err(LeaseError::Held { .. })), "29.9 s idle");
    assert!(matches!(lease.check(&b, Claim::Step, clock.at(40.0)), Err(LeaseError::Held { .. })), "steps never bind");
    assert_eq!(lease.status_json(clock.at(40.0))["driver"]["expired"], true);
    // Nobody else asked: the idle driver goes on.
    assert_eq!(ask(&mut lease, &a, Claim::Step, clock.at(100.0)), Ok(Grant::Drive));
    assert_eq!(ask(&mut lease, &b, RESET, clock.at(130.0)), Ok(Grant::Bind));
    let e = lease.check(&a, Claim::Step, clock.at(131.0)).expect_err("a lost it");
    let LeaseError::Lost { notice, driver } = &e else { panic!("{e:?}") };
    assert_eq!(notice.ended, Ended::Expired { by: b.clone() });
    assert_eq!(driver.as_ref().map(|d| d.client.clone()), Some(b));
    assert!(e.to_string().contains("expired"), "{e}");
    assert_eq!(e.to_json().expect("json")["ended"], "expired");
}

#[test]
fn takeover_binds_at_once_and_the_old_driver_is_told_on_every_later_request() {
    let clock = Clock::new();
    let (a, b) = (id("a"), id("b"));
    let mut lease = Lease::new(TIMEOUT);
    ask(&mut lease, &a, RESET, clock.at(0.0)).expect("bind");
    assert_eq!(ask(&mut lease, &b, TAKEOVER, clock.at(1.0)), Ok(Grant::Bind));
    for (t, claim) in [(2.0, Claim::Step), (3.0, RESET), (4.0, Claim::Step)] {
        let e = lease.check(&a, claim, clock.at(t)).expect_err("a was taken over");
        let LeaseError::Lost { notice, .. } = &e else { panic!("{e:?}") };
        assert_eq!(notice.ended, Ended::TakenOver { by: b.clone() });
        assert!(e.to_string().contains("took it over") && e.to_string().contains("\"b\" drives"), "{e}");
    }
    // A takes it back explicitly; now B is the one told.
    assert_eq!(ask(&mut lease, &a, TAKEOVER, clock.at(5.0)), Ok(Grant::Bind));
    assert!(matches!(lease.check(&a, Claim::Step, clock.at(6.0)), Ok(Grant::Drive)));
    assert!(matches!(lease.check(&b, Claim::Step, clock.at(6.0)), Err(LeaseError::Lost { .. })));
}

#[test]
fn a_lost_liveliness_token_frees_the_lease_and_tells_a_client_that_comes_back() {
    let clock = Clock::new();
    let (a, b) = (id("a"), id("b"));
    let mut lease = Lease::new(TIMEOUT);
    ask(&mut lease, &a, RESET, clock.at(0.0)).expect("bind");
    assert!(!lease.token_lost(&b, clock.at(1.0)), "another client's token is no business of the lease");
    assert!(lease.token_lost(&a, clock.at(1.0)));
    assert!(lease.driver().is_none());
    let e = lease.check(&a, Claim::Step, clock.at(2.0)).expect_err("a lost it");
    assert!(e.to_string().contains("liveliness token") && e.to_string().contains("nobody drives"), "{e}");
    assert_eq!(ask(&mut lease, &b, RESET, clock.at(2.0)), Ok(Grant::Bind), "freed at once, not after the timeout");
    // A reset of A's (after B releases) binds again and forgets the notice.
    lease.release(&b);
    assert_eq!(ask(&mut lease, &a, RESET, clock.at(3.0)), Ok(Grant::Bind));
    assert_eq!(ask(&mut lease, &a, Claim::Step, clock.at(3.5)), Ok(Grant::Drive));
}

#[test]
fn steps_are_counted_per_driver_and_status_says_who_drives() {
    let clock = Clock::new();
    let mut lease = Lease::new(Duration::from_secs(1));
    assert!(lease.status_json(clock.at(0.0))["driver"].is_null());
    ask(&mut lease, &id("a"), RESET, clock.at(0.0)).expect("bind");
    for t in 0..5 {
        ask(&mut lease, &id("a"), Claim::Step, clock.at(0.1 * t as f64)).expect("step");
    }
    let s = lease.status_json(clock.at(0.6));
    assert_eq!(s["timeout_s"], 1.0);
    let d = &s["driver"];
    assert_eq!((d["client"].as_str(), d["steps"].as_u64(), d["expired"].as_bool()), (Some("a"), Some(5), Some(false)));
    assert_eq!(d["since"], "2026-12-15T20:00:00Z");
    assert_eq!(d["since_unix_s"], 1_797_364_800.0);
    ask(&mut lease, &id("b"), RESET, clock.at(2.0)).expect("expired: b binds");
    assert_eq!(lease.status_json(clock.at(2.0))["driver"]["steps"], 0);
}

#[test]
fn notices_are_bounded() {
    let clock = Clock::new();
    let mut lease = Lease::new(TIMEOUT);
    for k in 0..100 {
        ask(&mut lease, &id(&format!("c{k}")), TAKEOVER, clock.at(k as f64)).expect("takeover");
    }
    assert!(lease.notices.len() <= NOTICES);
    assert!(matches!(lease.check(&id("c98"), Claim::Step, clock.at(101.0)), Err(LeaseError::Lost { .. })));
    assert!(matches!(lease.check(&id("c0"), Claim::Step, clock.at(101.0)), Err(LeaseError::Held { .. })));
}

#[test]
fn client_ids_are_key_expression_safe() {
    let (longest, too_long) = ("x".repeat(MAX_CLIENT_ID_BYTES), "x".repeat(MAX_CLIENT_ID_BYTES + 1));
    for good in ["a", "host-1234-9f3a", "learner_2.rank0", longest.as_str()] {
        assert_eq!(ClientId::parse(good).map(|c| c.as_str().to_string()), Ok(good.to_string()));
    }
    for bad in ["", "a/b", "*", "a;b", "a=b", "$x", "é", too_long.as_str()] {
        let e = ClientId::parse(bad).expect_err(bad);
        assert!(e.to_json().is_none() && e.to_string().contains("client id"), "{e}");
    }
}

#[test]
fn utc_formats_civil_dates() {
    let at = |s: u64| utc(UNIX_EPOCH + Duration::from_secs(s));
    assert_eq!(at(0), "1970-01-01T00:00:00Z");
    assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
    assert_eq!(at(1_797_364_800 + 3_723), "2026-12-15T21:02:03Z");
    assert_eq!(at(4_107_542_399), "2100-02-28T23:59:59Z");
}
