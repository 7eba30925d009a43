//! The body's lease, as a careful Spot user holds it: acquired, never
//! taken unless asked to (`take`), retained every [`RETAIN_EVERY`], and
//! given back on the way out. When another client takes it (the tablet,
//! say) the keeper stops retaining, says who holds it, and refuses to
//! hand out the lease for commands until it is acquired again.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use crate::bosdyn::api;
use crate::client::{Spot, SpotError, check_header, rpc, services, status_name};

/// The resource the bridge leases.
pub const BODY: &str = "body";

/// How often a held lease is retained.
pub const RETAIN_EVERY: Duration = Duration::from_secs(2);

const SERVICE: &str = "LeaseService";

fn client(
    spot: &Spot,
) -> Result<api::lease_service_client::LeaseServiceClient<crate::client::Authed>, SpotError> {
    Ok(api::lease_service_client::LeaseServiceClient::new(
        spot.service(SERVICE, services::LEASE)?,
    ))
}

fn owner_name(owner: Option<&api::LeaseOwner>) -> String {
    match owner {
        Some(o) if !o.user_name.is_empty() => format!("{} (user {})", o.client_name, o.user_name),
        Some(o) if !o.client_name.is_empty() => o.client_name.clone(),
        _ => "nobody".to_owned(),
    }
}

/// Acquires the body's lease; when someone holds it, takes it if `take`
/// says so and otherwise names the holder.
pub async fn acquire(spot: &Spot, take: bool) -> Result<api::Lease, SpotError> {
    let mut c = client(spot)?;
    let r = c
        .acquire_lease(api::AcquireLeaseRequest {
            header: Some(spot.header()),
            resource: BODY.to_owned(),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    use api::acquire_lease_response::Status;
    match Status::try_from(r.status) {
        Ok(Status::Ok) => r.lease.ok_or(SpotError::Refused {
            service: SERVICE,
            status: "STATUS_OK without a lease".to_owned(),
        }),
        Ok(Status::ResourceAlreadyClaimed) if !take => Err(SpotError::LeaseHeld {
            owner: owner_name(r.lease_owner.as_ref()),
        }),
        Ok(Status::ResourceAlreadyClaimed) => {
            tracing::warn!(
                "taking the body's lease from {} (--take-lease)",
                owner_name(r.lease_owner.as_ref())
            );
            let t = c
                .take_lease(api::TakeLeaseRequest {
                    header: Some(spot.header()),
                    resource: BODY.to_owned(),
                })
                .await
                .map_err(rpc(SERVICE))?
                .into_inner();
            check_header(SERVICE, t.header.as_ref())?;
            match api::take_lease_response::Status::try_from(t.status) {
                Ok(api::take_lease_response::Status::Ok) => t.lease.ok_or(SpotError::Refused {
                    service: SERVICE,
                    status: "STATUS_OK without a lease".to_owned(),
                }),
                _ => Err(SpotError::Refused {
                    service: SERVICE,
                    status: status_name(t.status, api::take_lease_response::Status::as_str_name),
                }),
            }
        }
        _ => Err(SpotError::Refused {
            service: SERVICE,
            status: status_name(r.status, Status::as_str_name),
        }),
    }
}

/// Retains `lease`: `Ok` while it is the one in force, else
/// [`SpotError::LeaseLost`] naming the holder.
pub async fn retain(spot: &Spot, lease: &api::Lease) -> Result<(), SpotError> {
    let r = client(spot)?
        .retain_lease(api::RetainLeaseRequest {
            header: Some(spot.header()),
            lease: Some(lease.clone()),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    lease_use(r.lease_use_result.as_ref())
}

/// A lease-use result: `Ok` for `STATUS_OK`, else the lease is lost.
pub fn lease_use(result: Option<&api::LeaseUseResult>) -> Result<(), SpotError> {
    use api::lease_use_result::Status;
    let status = result.map_or(0, |r| r.status);
    if status == Status::Ok as i32 {
        return Ok(());
    }
    Err(SpotError::LeaseLost {
        owner: owner_name(result.and_then(|r| r.owner.as_ref())),
        status: status_name(status, Status::as_str_name),
    })
}

/// Gives `lease` back.
pub async fn give_back(spot: &Spot, lease: &api::Lease) -> Result<(), SpotError> {
    let r = client(spot)?
        .return_lease(api::ReturnLeaseRequest {
            header: Some(spot.header()),
            lease: Some(lease.clone()),
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    use api::return_lease_response::Status;
    match Status::try_from(r.status) {
        Ok(Status::Ok) => Ok(()),
        _ => Err(SpotError::Refused {
            service: SERVICE,
            status: status_name(r.status, Status::as_str_name),
        }),
    }
}

#[derive(Debug, Clone)]
enum Held {
    Yes(api::Lease),
    Lost { owner: String, status: String },
}

/// Keeps a lease: retains it in the background until it is lost or
/// [`LeaseKeeper::finish`] gives it back.
#[derive(Debug)]
pub struct LeaseKeeper {
    spot: Spot,
    held: Arc<Mutex<Held>>,
    task: tokio::task::JoinHandle<()>,
}

impl LeaseKeeper {
    /// Acquires the lease ([`acquire`]) and starts retaining it every
    /// `every`.
    pub async fn start(spot: &Spot, take: bool, every: Duration) -> Result<Self, SpotError> {
        let lease = acquire(spot, take).await?;
        let held = Arc::new(Mutex::new(Held::Yes(lease)));
        let task = tokio::spawn(retain_loop(spot.clone(), held.clone(), every));
        Ok(Self {
            spot: spot.clone(),
            held,
            task,
        })
    }

    /// The lease for a command; [`SpotError::LeaseLost`] once lost.
    pub fn lease(&self) -> Result<api::Lease, SpotError> {
        match &*self.held.lock().unwrap_or_else(PoisonError::into_inner) {
            Held::Yes(l) => Ok(l.clone()),
            Held::Lost { owner, status } => Err(SpotError::LeaseLost {
                owner: owner.clone(),
                status: status.clone(),
            }),
        }
    }

    /// Stops retaining and gives the lease back if it is still held.
    pub async fn finish(self) -> Result<(), SpotError> {
        self.task.abort();
        let _ = self.task.await;
        let held = self
            .held
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        match held {
            Held::Yes(lease) => give_back(&self.spot, &lease).await,
            Held::Lost { .. } => Ok(()),
        }
    }
}

async fn retain_loop(spot: Spot, held: Arc<Mutex<Held>>, every: Duration) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let lease = match &*held.lock().unwrap_or_else(PoisonError::into_inner) {
            Held::Yes(l) => l.clone(),
            Held::Lost { .. } => return,
        };
        match retain(&spot, &lease).await {
            Ok(()) => {}
            Err(SpotError::LeaseLost { owner, status }) => {
                tracing::error!(
                    "the body's lease was lost ({status}; now held by {owner}): commands refused"
                );
                *held.lock().unwrap_or_else(PoisonError::into_inner) = Held::Lost { owner, status };
                return;
            }
            // A failed call is no lost lease: the next tick tries again.
            Err(e) => tracing::warn!("retaining the lease: {e}"),
        }
    }
}

/// Who holds the body's lease now (`None`: nobody).
pub async fn holder(spot: &Spot) -> Result<Option<String>, SpotError> {
    let r = client(spot)?
        .list_leases(api::ListLeasesRequest {
            header: Some(spot.header()),
            include_full_lease_info: false,
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    Ok(r.resources
        .iter()
        .find(|l| l.resource == BODY)
        .and_then(|l| l.lease_owner.as_ref())
        .filter(|o| !o.client_name.is_empty())
        .map(|o| owner_name(Some(o))))
}
