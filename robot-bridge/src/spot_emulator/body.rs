//! What the emulated robot's services share about its body: who holds
//! the lease, the e-stop configuration and each endpoint's check-ins,
//! and the motors' power. The e-stop is judged every
//! [`super::ESTOP_TICK`] and whenever the body is looked at: an endpoint
//! that has not checked in within its timeout, or that asks for a stop,
//! cuts the motors (and they stay off until powered on again).

use std::time::{Duration, Instant};

use spot_api::bosdyn::api;

/// The lease's one resource.
pub const BODY: &str = "body";

/// How long a lease nobody retains stays claimed.
pub const LEASE_STALE_AFTER: Duration = Duration::from_secs(5);

/// One registered e-stop endpoint.
#[derive(Debug, Clone)]
pub struct Endpoint {
    /// As registered (its unique id given by the robot).
    pub endpoint: api::EstopEndpoint,
    /// The challenge its next check-in must answer.
    pub challenge: u64,
    /// When it last checked in with the right answer.
    pub last_valid: Option<Instant>,
    /// The stop level it last asked for.
    pub stop_level: api::EstopStopLevel,
}

/// The body.
#[derive(Debug)]
pub struct Body {
    /// The current lease (none before the first acquisition).
    pub lease: Option<api::Lease>,
    /// Its owner (none once returned).
    pub owner: Option<api::LeaseOwner>,
    /// When the lease was last granted or retained: one not retained for
    /// [`LEASE_STALE_AFTER`] may be acquired by another client, as on a
    /// robot (a crashed owner does not hold it for ever).
    pub retained_at: Option<Instant>,
    /// The e-stop configuration in force.
    pub estop_config: api::EstopConfig,
    /// The registered endpoints, by unique id.
    pub endpoints: Vec<Endpoint>,
    /// Whether the motors are powered.
    pub motors_on: bool,
    /// Why the motors were last cut by the e-stop (for people).
    pub cut_because: String,
    next_id: u64,
}

impl Default for Body {
    fn default() -> Self {
        Self {
            lease: None,
            owner: None,
            retained_at: None,
            estop_config: api::EstopConfig {
                endpoints: vec![],
                unique_id: "config-0".to_owned(),
            },
            endpoints: vec![],
            motors_on: false,
            cut_because: String::new(),
            next_id: 1,
        }
    }
}

fn nanos_duration(d: Option<&spot_api::prost_types::Duration>) -> Duration {
    let n = d.map_or(0, spot_api::time::duration_nanos).max(0);
    Duration::from_nanos(u64::try_from(n).unwrap_or(u64::MAX))
}

impl Body {
    /// A fresh id with `prefix`.
    pub fn fresh_id(&mut self, prefix: &str) -> String {
        self.next_id += 1;
        format!("{prefix}-{}", self.next_id)
    }

    /// Why the e-stop stops the robot now, if it does: no endpoint, one
    /// that timed out, or one asking for a stop.
    pub fn estop_reason(&self) -> Option<String> {
        if self.endpoints.is_empty() {
            return Some("no e-stop endpoint is registered".to_owned());
        }
        self.endpoints.iter().find_map(|e| {
            let name = &e.endpoint.name;
            let timeout = nanos_duration(e.endpoint.timeout.as_ref());
            match e.last_valid {
                None => Some(format!("e-stop endpoint {name:?} has not checked in")),
                Some(t) if t.elapsed() > timeout => Some(format!(
                    "e-stop endpoint {name:?} missed its check-in ({:.2} s since the last, timeout {:.2} s)",
                    t.elapsed().as_secs_f64(),
                    timeout.as_secs_f64()
                )),
                Some(_) if e.stop_level != api::EstopStopLevel::EstopLevelNone => {
                    Some(format!("e-stop endpoint {name:?} asks for {}", e.stop_level.as_str_name()))
                }
                Some(_) => None,
            }
        })
    }

    /// Applies the e-stop: motors cut while it stops the robot.
    pub fn judge(&mut self) {
        if let Some(why) = self.estop_reason()
            && self.motors_on
        {
            tracing::warn!("e-stop: motors cut: {why}");
            self.motors_on = false;
            self.cut_because = why;
        }
    }

    /// Whether `lease` is the one in force, as a lease-use result.
    pub fn use_lease(&self, lease: Option<&api::Lease>) -> api::LeaseUseResult {
        use api::lease_use_result::Status;
        let status = match (lease, &self.lease, &self.owner) {
            (None, _, _) => Status::InvalidLease,
            (Some(l), _, _) if l.resource != BODY => Status::InvalidLease,
            (Some(_), None, _) | (Some(_), Some(_), None) => Status::Revoked,
            (Some(l), Some(cur), Some(_)) if l.epoch != cur.epoch => Status::WrongEpoch,
            // The lease in force, or a sublease of it (its sequence
            // extended).
            (Some(l), Some(cur), Some(_)) if l.sequence.starts_with(&cur.sequence) => Status::Ok,
            (Some(l), Some(cur), Some(_)) if l.sequence < cur.sequence => Status::Older,
            // Newer than any this robot issued.
            (Some(_), Some(_), Some(_)) => Status::InvalidLease,
        };
        api::LeaseUseResult {
            status: status as i32,
            owner: self.owner.clone(),
            attempted_lease: lease.cloned(),
            latest_known_lease: self.lease.clone(),
            ..api::LeaseUseResult::default()
        }
    }

    /// A new lease for `owner`, one sequence number past the last.
    pub fn grant(&mut self, owner: api::LeaseOwner) -> api::Lease {
        let sequence = self
            .lease
            .as_ref()
            .and_then(|l| l.sequence.first().copied())
            .unwrap_or(0)
            + 1;
        let lease = api::Lease {
            resource: BODY.to_owned(),
            epoch: "epoch-1".to_owned(),
            sequence: vec![sequence],
            client_names: vec![owner.client_name.clone()],
        };
        self.lease = Some(lease.clone());
        self.owner = Some(owner);
        self.retained_at = Some(Instant::now());
        lease
    }

    /// Whether someone holds the lease and retains it.
    pub fn claimed(&self) -> bool {
        self.owner.is_some()
            && self
                .retained_at
                .is_some_and(|t| t.elapsed() < LEASE_STALE_AFTER)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lease_in_force_and_its_subleases_pass_and_older_ones_do_not() {
        use api::lease_use_result::Status;
        let mut body = Body::default();
        let owner = |n: &str| api::LeaseOwner {
            client_name: n.to_owned(),
            user_name: String::new(),
        };
        let first = body.grant(owner("bridge"));
        let second = body.grant(owner("tablet"));
        let status = |l: &api::Lease| body.use_lease(Some(l)).status;
        assert_eq!(status(&second), Status::Ok as i32);
        let mut sub = second.clone();
        sub.sequence.push(0);
        assert_eq!(
            status(&sub),
            Status::Ok as i32,
            "a sublease of the lease in force"
        );
        assert_eq!(status(&first), Status::Older as i32);
        let mut other = second.clone();
        other.epoch = "epoch-9".to_owned();
        assert_eq!(status(&other), Status::WrongEpoch as i32);
        assert_eq!(body.use_lease(None).status, Status::InvalidLease as i32);
        body.owner = None;
        assert_eq!(
            body.use_lease(Some(&second)).status,
            Status::Revoked as i32,
            "returned"
        );
    }
}
