//! `LeaseService`: one resource, `body`. Acquiring it while someone holds
//! it is `STATUS_RESOURCE_ALREADY_CLAIMED` (naming the owner); taking it
//! always succeeds (as the tablet does), leaving the old holder's lease
//! older; retaining reports whether a lease is still the one in force.

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;
use super::body::BODY;

/// The service.
#[derive(Debug)]
pub struct Lease(pub Arc<Robot>);

fn owner(header: Option<&api::RequestHeader>) -> api::LeaseOwner {
    api::LeaseOwner {
        client_name: header.map(|h| h.client_name.clone()).unwrap_or_default(),
        user_name: String::new(),
    }
}

fn resource(name: &str) -> Result<(), Status> {
    if name == BODY {
        Ok(())
    } else {
        Err(Status::invalid_argument(format!(
            "lease resource {name:?}: this robot has only {BODY:?}"
        )))
    }
}

#[tonic::async_trait]
impl api::lease_service_server::LeaseService for Lease {
    async fn acquire_lease(
        &self,
        request: Request<api::AcquireLeaseRequest>,
    ) -> Result<Response<api::AcquireLeaseResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::acquire_lease_response::Status as S;
        if resource(&r.resource).is_err() {
            return Ok(Response::new(api::AcquireLeaseResponse {
                header: Some(self.0.header(r.header, received)),
                status: S::InvalidResource as i32,
                ..Default::default()
            }));
        }
        let mut body = self.0.body();
        let (status, lease) = if body.claimed() {
            (S::ResourceAlreadyClaimed, None)
        } else {
            (S::Ok, Some(body.grant(owner(r.header.as_ref()))))
        };
        let lease_owner = body.owner.clone();
        drop(body);
        Ok(Response::new(api::AcquireLeaseResponse {
            header: Some(self.0.header(r.header, received)),
            status: status as i32,
            lease,
            lease_owner,
        }))
    }

    async fn take_lease(
        &self,
        request: Request<api::TakeLeaseRequest>,
    ) -> Result<Response<api::TakeLeaseResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        resource(&r.resource)?;
        let mut body = self.0.body();
        let lease = body.grant(owner(r.header.as_ref()));
        let lease_owner = body.owner.clone();
        drop(body);
        Ok(Response::new(api::TakeLeaseResponse {
            header: Some(self.0.header(r.header, received)),
            status: api::take_lease_response::Status::Ok as i32,
            lease: Some(lease),
            lease_owner,
        }))
    }

    async fn return_lease(
        &self,
        request: Request<api::ReturnLeaseRequest>,
    ) -> Result<Response<api::ReturnLeaseResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::return_lease_response::Status as S;
        let mut body = self.0.body();
        let held =
            body.use_lease(r.lease.as_ref()).status == api::lease_use_result::Status::Ok as i32;
        if held {
            body.owner = None;
        }
        drop(body);
        Ok(Response::new(api::ReturnLeaseResponse {
            header: Some(self.0.header(r.header, received)),
            status: if held { S::Ok } else { S::NotActiveLease } as i32,
        }))
    }

    async fn list_leases(
        &self,
        request: Request<api::ListLeasesRequest>,
    ) -> Result<Response<api::ListLeasesResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let body = self.0.body();
        let resource = api::LeaseResource {
            resource: BODY.to_owned(),
            lease: body.lease.clone(),
            lease_owner: body.owner.clone(),
            ..Default::default()
        };
        drop(body);
        Ok(Response::new(api::ListLeasesResponse {
            header: Some(self.0.header(r.header, received)),
            resources: vec![resource],
            resource_tree: Some(api::ResourceTree {
                resource: BODY.to_owned(),
                sub_resources: vec![],
            }),
        }))
    }

    async fn retain_lease(
        &self,
        request: Request<api::RetainLeaseRequest>,
    ) -> Result<Response<api::RetainLeaseResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let result = {
            let mut body = self.0.body();
            let result = body.use_lease(r.lease.as_ref());
            if result.status == api::lease_use_result::Status::Ok as i32 {
                body.retained_at = Some(std::time::Instant::now());
            }
            result
        };
        Ok(Response::new(api::RetainLeaseResponse {
            header: Some(self.0.header(r.header, received)),
            lease_use_result: Some(result),
        }))
    }
}
