//! `EstopService`: a client sets a configuration with its endpoint's slot
//! (its timeout), registers its endpoint in that slot (the robot gives it
//! a unique id) and then checks in, each check-in answering the last
//! challenge with its bitwise complement; a wrong answer is
//! `STATUS_INCORRECT_CHALLENGE_RESPONSE` with the challenge to answer. The
//! motors stay off while an endpoint is missing, late or asking for a
//! stop ([`super::body::Body::judge`]).

use std::sync::Arc;
use std::time::Instant;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;
use super::body::Endpoint;

/// The service.
#[derive(Debug)]
pub struct Estop(pub Arc<Robot>);

#[tonic::async_trait]
impl api::estop_service_server::EstopService for Estop {
    async fn register_estop_endpoint(
        &self,
        request: Request<api::RegisterEstopEndpointRequest>,
    ) -> Result<Response<api::RegisterEstopEndpointResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::register_estop_endpoint_response::Status as S;
        let mut body = self.0.body();
        let slot = r.target_endpoint.as_ref().and_then(|t| {
            body.estop_config
                .endpoints
                .iter()
                .find(|e| e.role == t.role)
                .cloned()
        });
        let (status, new_endpoint) = match (&r.new_endpoint, slot) {
            _ if r.target_config_id != body.estop_config.unique_id => (S::ConfigMismatch, None),
            (None, _) => (S::InvalidEndpoint, None),
            (Some(_), None) => (S::EndpointMismatch, None),
            (Some(new), Some(slot)) => {
                let endpoint = api::EstopEndpoint {
                    unique_id: body.fresh_id("endpoint"),
                    role: slot.role.clone(),
                    timeout: slot.timeout,
                    cut_power_timeout: slot.cut_power_timeout,
                    name: new.name.clone(),
                };
                let challenge = rand::random::<u64>();
                body.endpoints.retain(|e| e.endpoint.role != slot.role);
                body.endpoints.push(Endpoint {
                    endpoint: endpoint.clone(),
                    challenge,
                    last_valid: None,
                    stop_level: api::EstopStopLevel::EstopLevelCut,
                });
                (S::Success, Some(endpoint))
            }
        };
        drop(body);
        Ok(Response::new(api::RegisterEstopEndpointResponse {
            header: Some(self.0.header(r.header.clone(), received)),
            request: Some(r),
            new_endpoint,
            status: status as i32,
        }))
    }

    async fn deregister_estop_endpoint(
        &self,
        request: Request<api::DeregisterEstopEndpointRequest>,
    ) -> Result<Response<api::DeregisterEstopEndpointResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::deregister_estop_endpoint_response::Status as S;
        let mut body = self.0.body();
        let id = r
            .target_endpoint
            .as_ref()
            .map(|e| e.unique_id.clone())
            .unwrap_or_default();
        let before = body.endpoints.len();
        let status = if body.motors_on {
            S::MotorsOn
        } else {
            body.endpoints.retain(|e| e.endpoint.unique_id != id);
            if body.endpoints.len() < before {
                S::Success
            } else {
                S::EndpointMismatch
            }
        };
        body.judge();
        drop(body);
        Ok(Response::new(api::DeregisterEstopEndpointResponse {
            header: Some(self.0.header(r.header.clone(), received)),
            request: Some(r),
            status: status as i32,
        }))
    }

    async fn estop_check_in(
        &self,
        request: Request<api::EstopCheckInRequest>,
    ) -> Result<Response<api::EstopCheckInResponse>, Status> {
        let received = self.0.now_ns();
        if let Some(after) = self.0.behaviour.drop_estop_checkins_after {
            let first = *self
                .0
                .first_checkin
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .get_or_insert_with(std::time::Instant::now);
            if first.elapsed() > after {
                return Err(Status::unavailable("the check-in was lost (fault knob)"));
            }
        }
        let r = request.into_inner();
        use api::estop_check_in_response::Status as S;
        let mut body = self.0.body();
        body.judge();
        let id = r
            .endpoint
            .as_ref()
            .map(|e| e.unique_id.clone())
            .unwrap_or_default();
        let (status, challenge) = match body
            .endpoints
            .iter_mut()
            .find(|e| e.endpoint.unique_id == id)
        {
            None => (S::EndpointUnknown, 0),
            Some(e) => {
                let answered = r.challenge == e.challenge && r.response == !e.challenge;
                if answered {
                    e.last_valid = Some(Instant::now());
                    e.stop_level = api::EstopStopLevel::try_from(r.stop_level)
                        .unwrap_or(api::EstopStopLevel::EstopLevelCut);
                }
                e.challenge = rand::random::<u64>();
                let status = if answered {
                    S::Ok
                } else {
                    S::IncorrectChallengeResponse
                };
                (status, e.challenge)
            }
        };
        body.judge();
        drop(body);
        Ok(Response::new(api::EstopCheckInResponse {
            header: Some(self.0.header(r.header.clone(), received)),
            request: Some(r),
            challenge,
            status: status as i32,
        }))
    }

    async fn get_estop_config(
        &self,
        request: Request<api::GetEstopConfigRequest>,
    ) -> Result<Response<api::GetEstopConfigResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let active_config = Some(self.0.body().estop_config.clone());
        Ok(Response::new(api::GetEstopConfigResponse {
            header: Some(self.0.header(r.header.clone(), received)),
            request: Some(r),
            active_config,
        }))
    }

    async fn set_estop_config(
        &self,
        request: Request<api::SetEstopConfigRequest>,
    ) -> Result<Response<api::SetEstopConfigResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::set_estop_config_response::Status as S;
        let mut body = self.0.body();
        let status = match &r.config {
            _ if r.target_config_id != body.estop_config.unique_id => S::InvalidId,
            None => S::InvalidId,
            Some(_) if body.motors_on => S::MotorsOn,
            Some(config) => {
                let unique_id = body.fresh_id("config");
                body.estop_config = api::EstopConfig {
                    endpoints: config
                        .endpoints
                        .iter()
                        .map(|e| api::EstopEndpoint {
                            unique_id: String::new(),
                            ..e.clone()
                        })
                        .collect(),
                    unique_id,
                };
                // A new configuration drops the endpoints registered
                // under the old one.
                body.endpoints.clear();
                body.judge();
                S::Success
            }
        };
        let active_config = Some(body.estop_config.clone());
        drop(body);
        Ok(Response::new(api::SetEstopConfigResponse {
            header: Some(self.0.header(r.header.clone(), received)),
            request: Some(r),
            active_config,
            status: status as i32,
        }))
    }

    async fn get_estop_system_status(
        &self,
        request: Request<api::GetEstopSystemStatusRequest>,
    ) -> Result<Response<api::GetEstopSystemStatusResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let mut body = self.0.body();
        body.judge();
        let reason = body.estop_reason();
        let status = api::EstopSystemStatus {
            endpoints: body
                .endpoints
                .iter()
                .map(|e| api::EstopEndpointWithStatus {
                    endpoint: Some(e.endpoint.clone()),
                    stop_level: e.stop_level as i32,
                    time_since_valid_response: e.last_valid.map(|t| {
                        spot_api::time::duration_from_nanos(t.elapsed().as_nanos() as i128)
                    }),
                })
                .collect(),
            stop_level: if reason.is_some() {
                api::EstopStopLevel::EstopLevelCut
            } else {
                api::EstopStopLevel::EstopLevelNone
            } as i32,
            stop_level_details: reason.unwrap_or_default(),
        };
        drop(body);
        Ok(Response::new(api::GetEstopSystemStatusResponse {
            header: Some(self.0.header(r.header, received)),
            status: Some(status),
        }))
    }
}
