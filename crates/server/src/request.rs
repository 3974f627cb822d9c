//! How the server reads a request: its client, its output destination, its takeover flag,
//! and the error reply when it is refused.

use zenoh::query::Parameters;

use crate::lease::{ClientId, LeaseError};
use crate::wire::WireError;

/// Where a request wants its output: in the reply, or in an output slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Out {
    /// The encoded output in the reply (or on `…/obs` for streamed steps).
    Reply,
    /// The output in an output slot; the reply names it.
    Slot,
}

impl Out {
    /// `out=slot` (query parameter or attachment) or nothing.
    pub fn parse(value: Option<&str>) -> Result<Out, WireError> {
        match value {
            None | Some("reply") => Ok(Out::Reply),
            Some("slot") => Ok(Out::Slot),
            Some(v) => Err(WireError(format!("unknown output destination out={v:?}; expected reply or slot"))),
        }
    }
}

/// Why a request was refused: the error reply `{"error": "...", "lease": {...}}` (`"lease"`
/// only when the lease refused it).
pub struct Refusal {
    /// What is wrong, for people.
    pub error: String,
    /// The lease's account ([`LeaseError::to_json`]), when the lease refused the request.
    pub lease: Option<serde_json::Value>,
}

impl From<WireError> for Refusal {
    fn from(e: WireError) -> Refusal {
        Refusal { error: e.0, lease: None }
    }
}

impl From<LeaseError> for Refusal {
    fn from(e: LeaseError) -> Refusal {
        Refusal { lease: e.to_json(), error: e.to_string() }
    }
}

impl Refusal {
    /// The error reply's JSON.
    pub fn to_json(&self) -> String {
        let mut v = serde_json::json!({ "error": self.error });
        if let Some(lease) = &self.lease {
            v["lease"] = lease.clone();
        }
        v.to_string()
    }
}

/// The client a request names (`client=<id>`).
pub fn client_of(params: &Parameters, what: &str) -> Result<ClientId, LeaseError> {
    match params.get("client") {
        Some(c) => ClientId::parse(c),
        None => Err(LeaseError::BadClient(format!(
            "{what} must name its client: add the parameter client=<id> (one id per learner; see `status`)"
        ))),
    }
}

/// The `takeover` parameter of a reset: absent or `false`, `true` (or bare `takeover`).
pub fn takeover_of(params: &Parameters) -> Result<bool, WireError> {
    match params.get("takeover") {
        None | Some("false") => Ok(false),
        Some("true") | Some("") => Ok(true),
        Some(v) => Err(WireError(format!("takeover={v:?}: expected true or false"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_name_a_valid_client_or_are_told_how() {
        let p = Parameters::from("client=learner-1;out=slot");
        assert_eq!(client_of(&p, "a step").map(|c| c.as_str().to_string()), Ok("learner-1".to_string()));
        let e = client_of(&Parameters::from("out=slot"), "a step").expect_err("no client");
        assert!(e.to_string().contains("a step must name its client: add the parameter client=<id>"), "{e}");
        assert!(client_of(&Parameters::from("client=a*b"), "a step").is_err());
    }

    #[test]
    fn takeover_is_true_false_or_an_error() {
        let t = |s: &str| takeover_of(&Parameters::from(s)).map_err(|e| e.0);
        assert_eq!(t("client=a"), Ok(false));
        assert_eq!(t("client=a;takeover=false"), Ok(false));
        assert_eq!(t("client=a;takeover=true"), Ok(true));
        assert_eq!(t("client=a;takeover"), Ok(true));
        assert!(t("takeover=yes").expect_err("yes").contains("expected true or false"));
    }

    #[test]
    fn lease_refusals_carry_the_lease_object_and_bad_input_does_not() {
        let wire = Refusal::from(WireError("bad shape".into()));
        assert_eq!(serde_json::from_str::<serde_json::Value>(&wire.to_json()).expect("json"), serde_json::json!({"error": "bad shape"}));
        let c = ClientId::parse("b").expect("id");
        let lease: serde_json::Value = serde_json::from_str(&Refusal::from(LeaseError::NotDriving(c)).to_json()).expect("json");
        assert_eq!(lease["lease"]["code"], "none");
        assert!(lease["error"].as_str().is_some_and(|e| e.starts_with("step before reset")), "{lease}");
    }
}
