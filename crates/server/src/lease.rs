//! The lease of a served batch of arenas: one client drives it at a time.
//!
//! Requests that change the arenas (`reset`, `step`, `…/act` samples) name a [`ClientId`].
//! A reset binds a free lease to its client, which then drives: its steps are served, the
//! steps and resets of every other client are refused with a [`LeaseError`] naming the
//! driver, and nothing changes. The lease ends when the driver releases it, when its zenoh
//! liveliness token disappears ([`Lease::token_lost`]), or, once the driver has made no
//! request for the lease timeout, when another client resets (an idle driver keeps the lease
//! while nobody else asks for it, so a learner's long update never costs it its arenas). A
//! reset with `takeover` takes the lease from any driver. A client whose lease was taken over,
//! expired or lost with its token is told so on its next request ([`LeaseError::Lost`]).
//!
//! Time comes in as a [`Now`], so that the rules are tested without sleeping.

use std::collections::VecDeque;
use std::fmt;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Longest client id, in bytes.
pub const MAX_CLIENT_ID_BYTES: usize = 64;
/// Ended leases remembered to tell their clients on their next request.
const NOTICES: usize = 16;

/// A client's name in requests (`client=<id>`) and in its liveliness token
/// `corral/v1/<server>/client/<id>`: 1 to [`MAX_CLIENT_ID_BYTES`] of `A-Z a-z 0-9 - _ .`.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct ClientId(String);

impl ClientId {
    /// The id `s`, or an error saying what is wrong with it.
    pub fn parse(s: &str) -> Result<ClientId, LeaseError> {
        let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.');
        if s.is_empty() || s.len() > MAX_CLIENT_ID_BYTES || !s.chars().all(ok) {
            return Err(LeaseError::BadClient(format!(
                "client id {s:?} must be 1 to {MAX_CLIENT_ID_BYTES} characters of A-Z a-z 0-9 - _ ."
            )));
        }
        Ok(ClientId(s.to_string()))
    }

    /// The id as requests spell it.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for ClientId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.0)
    }
}

/// The time of a request: monotonic for timeouts, wall clock for what replies say.
#[derive(Clone, Copy, Debug)]
pub struct Now {
    /// Measures idle times and the lease timeout.
    pub mono: Instant,
    /// Stamps `since` and `at` in replies.
    pub wall: SystemTime,
}

impl Now {
    /// The system's clocks now.
    pub fn system() -> Now {
        Now { mono: Instant::now(), wall: SystemTime::now() }
    }
}

/// What a request asks of the lease.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Claim {
    /// A reset: binds a free (or expired) lease; with `takeover`, any lease.
    Reset {
        /// Take the lease from the current driver, whoever it is.
        takeover: bool,
    },
    /// A step (query or `…/act` sample): only the driver's are served.
    Step,
}

/// The client that drives the arenas.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Driver {
    /// Who drives.
    pub client: ClientId,
    /// When its reset bound the lease (wall clock).
    pub since: SystemTime,
    /// Its last served request (monotonic).
    pub last_request: Instant,
    /// Step outputs served to it since it bound the lease (resets not counted).
    pub steps: u64,
}

/// How a client's lease ended without its asking.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Ended {
    /// `by` reset with `takeover`.
    TakenOver { by: ClientId },
    /// The client made no request for the lease timeout and `by` reset.
    Expired { by: ClientId },
    /// The client's liveliness token disappeared (its session closed or its link broke).
    TokenLost,
}

/// An ended lease, kept to tell its client.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Notice {
    /// Whose lease ended.
    pub client: ClientId,
    /// How.
    pub ended: Ended,
    /// When (wall clock).
    pub at: SystemTime,
}

/// A request the lease refuses; nothing changed.
#[derive(thiserror::Error, Debug, Clone, PartialEq, Eq)]
pub enum LeaseError {
    /// The request names no valid client id.
    #[error("{0}")]
    BadClient(String),
    /// Another client drives.
    #[error(
        "driven by client {} since {} ({} steps, last request {:.1} s ago; lease timeout {} s): \
         this client does not drive it",
        .driver.client, utc(.driver.since), .driver.steps, .idle.as_secs_f64(), .timeout.as_secs_f64()
    )]
    Held {
        driver: Box<Driver>,
        /// Time since the driver's last request.
        idle: Duration,
        timeout: Duration,
    },
    /// The client drove, and its lease ended without its asking.
    #[error("{}", lost_message(.notice, .driver.as_deref()))]
    Lost { notice: Notice, driver: Option<Box<Driver>> },
    /// A step from a client that holds no lease, and nobody drives.
    #[error("step before reset: client {0} holds no lease on this server; a reset takes it")]
    NotDriving(ClientId),
}

fn lost_message(n: &Notice, driver: Option<&Driver>) -> String {
    let how = match &n.ended {
        Ended::TakenOver { by } => format!("client {by} took it over"),
        Ended::Expired { by } => format!("it expired (no request for the lease timeout) and client {by} took it"),
        Ended::TokenLost => "its zenoh liveliness token disappeared (session closed or link lost)".to_string(),
    };
    let now = match driver {
        Some(d) => format!("client {} drives since {}", d.client, utc(d.since)),
        None => "nobody drives now; a reset takes the lease".to_string(),
    };
    format!("the lease of client {} ended at {}: {how}; {now}", n.client, utc(n.at))
}

impl LeaseError {
    /// The `"lease"` object of the error reply: `{"code": "held" | "lost" | "none", "driver",
    /// "since", ...}`; `None` for a bad client id (a plain bad request).
    pub fn to_json(&self) -> Option<serde_json::Value> {
        let driver = |d: Option<&Driver>| {
            serde_json::json!({
                "driver": d.map(|d| d.client.as_str()),
                "since": d.map(|d| utc(d.since)),
            })
        };
        let mut v = match self {
            LeaseError::BadClient(_) => return None,
            LeaseError::Held { driver: d, .. } => {
                let mut v = driver(Some(d));
                v["code"] = "held".into();
                v
            }
            LeaseError::Lost { notice, driver: d } => {
                let mut v = driver(d.as_deref());
                v["code"] = "lost".into();
                v["ended_at"] = utc(notice.at).into();
                v["ended"] = match &notice.ended {
                    Ended::TakenOver { .. } => "taken_over",
                    Ended::Expired { .. } => "expired",
                    Ended::TokenLost => "token_lost",
                }
                .into();
                v
            }
            LeaseError::NotDriving(_) => {
                let mut v = driver(None);
                v["code"] = "none".into();
                v
            }
        };
        v["client"] = match self {
            LeaseError::Lost { notice, .. } => notice.client.as_str().into(),
            LeaseError::NotDriving(c) => c.as_str().into(),
            _ => serde_json::Value::Null,
        };
        Some(v)
    }
}

/// What [`Lease::check`] grants; [`Lease::commit`] it once the request was served.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Grant {
    /// The client drives and goes on driving.
    Drive,
    /// The client takes the lease (free, expired, or taken over).
    Bind,
}

/// The lease state of one server (see the module docs).
#[derive(Debug)]
pub struct Lease {
    timeout: Duration,
    driver: Option<Driver>,
    /// Leases that ended without their clients' asking, newest last.
    notices: VecDeque<Notice>,
}

impl Lease {
    /// A free lease whose driver may idle `timeout` before another client's reset takes it.
    pub fn new(timeout: Duration) -> Lease {
        Lease { timeout, driver: None, notices: VecDeque::new() }
    }

    /// The idle time after which another client's reset takes the lease.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Who drives, if anyone.
    pub fn driver(&self) -> Option<&Driver> {
        self.driver.as_ref()
    }

    /// Whether `client` may make a request of kind `claim` now; changes nothing.
    pub fn check(&self, client: &ClientId, claim: Claim, now: Now) -> Result<Grant, LeaseError> {
        let boxed = |d: &Driver| Box::new(d.clone());
        match (&self.driver, claim) {
            (Some(d), _) if d.client == *client => Ok(Grant::Drive),
            (None, Claim::Reset { .. }) => Ok(Grant::Bind),
            (Some(_), Claim::Reset { takeover: true }) => Ok(Grant::Bind),
            (Some(d), Claim::Reset { takeover: false }) if self.idle(d, now) >= self.timeout => Ok(Grant::Bind),
            (driver, _) => match self.notice(client) {
                Some(n) => Err(LeaseError::Lost { notice: n.clone(), driver: driver.as_ref().map(boxed) }),
                None => match driver {
                    Some(d) => Err(LeaseError::Held { driver: boxed(d), idle: self.idle(d, now), timeout: self.timeout }),
                    None => Err(LeaseError::NotDriving(client.clone())),
                },
            },
        }
    }

    /// Records a request [`Lease::check`] granted and that was served: the driver's idle
    /// time restarts, a step is counted, and a binding client displaces the driver (who is
    /// told on its next request).
    pub fn commit(&mut self, client: &ClientId, claim: Claim, grant: Grant, now: Now) {
        if grant == Grant::Bind {
            if let Some(old) = self.driver.take().filter(|d| d.client != *client) {
                let ended = if self.idle(&old, now) >= self.timeout && claim == (Claim::Reset { takeover: false }) {
                    Ended::Expired { by: client.clone() }
                } else {
                    Ended::TakenOver { by: client.clone() }
                };
                self.remember(Notice { client: old.client, ended, at: now.wall });
            }
            self.notices.retain(|n| n.client != *client);
            self.driver = Some(Driver { client: client.clone(), since: now.wall, last_request: now.mono, steps: 0 });
        }
        if let Some(d) = self.driver.as_mut().filter(|d| d.client == *client) {
            d.last_request = now.mono;
            if claim == Claim::Step {
                d.steps += 1;
            }
        }
    }

    /// Ends `client`'s lease at its own request; `true` if it drove. Forgets its notices.
    pub fn release(&mut self, client: &ClientId) -> bool {
        self.notices.retain(|n| n.client != *client);
        if self.driver.as_ref().is_some_and(|d| d.client == *client) {
            self.driver = None;
            true
        } else {
            false
        }
    }

    /// `client`'s liveliness token disappeared: ends its lease if it drove; `true` if so.
    pub fn token_lost(&mut self, client: &ClientId, now: Now) -> bool {
        if self.driver.as_ref().is_some_and(|d| d.client == *client) {
            self.driver = None;
            self.remember(Notice { client: client.clone(), ended: Ended::TokenLost, at: now.wall });
            true
        } else {
            false
        }
    }

    /// The lease part of the `status` and `spec` replies: `{"driver": null | {"client",
    /// "since", "since_unix_s", "steps", "idle_s", "expired"}, "timeout_s"}`.
    pub fn status_json(&self, now: Now) -> serde_json::Value {
        let driver = self.driver.as_ref().map(|d| {
            let idle = self.idle(d, now);
            serde_json::json!({
                "client": d.client.as_str(),
                "since": utc(d.since),
                "since_unix_s": d.since.duration_since(UNIX_EPOCH).map(|t| t.as_secs_f64()).unwrap_or(0.0),
                "steps": d.steps,
                "idle_s": idle.as_secs_f64(),
                "expired": idle >= self.timeout,
            })
        });
        serde_json::json!({ "driver": driver, "timeout_s": self.timeout.as_secs_f64() })
    }

    fn idle(&self, d: &Driver, now: Now) -> Duration {
        now.mono.saturating_duration_since(d.last_request)
    }

    fn notice(&self, client: &ClientId) -> Option<&Notice> {
        self.notices.iter().rev().find(|n| n.client == *client)
    }

    fn remember(&mut self, n: Notice) {
        self.notices.retain(|old| old.client != n.client);
        if self.notices.len() == NOTICES {
            self.notices.pop_front();
        }
        self.notices.push_back(n);
    }
}

/// `t` as UTC ISO 8601 to the second, e.g. `2026-12-15T20:10:03Z`.
pub fn utc(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // NOTE: days to a civil date in the proleptic Gregorian calendar (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
#[path = "lease_tests.rs"]
mod tests;
