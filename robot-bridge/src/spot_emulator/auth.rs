//! `AuthService`: the login gives a token; a wrong one is
//! `STATUS_INVALID_LOGIN`, and a token already issued may be exchanged
//! for a fresh one.

use std::sync::Arc;

use spot_api::bosdyn::api;
use tonic::{Request, Response, Status};

use super::Robot;

/// The service.
#[derive(Debug)]
pub struct Auth(pub Arc<Robot>);

#[tonic::async_trait]
impl api::auth_service_server::AuthService for Auth {
    async fn get_auth_token(
        &self,
        request: Request<api::GetAuthTokenRequest>,
    ) -> Result<Response<api::GetAuthTokenResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::get_auth_token_response::Status as S;
        let b = &self.0.behaviour;
        let login = !r.username.is_empty() && r.username == b.username && r.password == b.password;
        let renewal = !r.token.is_empty() && self.0.issued(&r.token);
        let (status, token) = if login || renewal {
            let token = format!("{:032x}", rand::random::<u128>());
            self.0.issue(token.clone());
            (S::Ok, token)
        } else if r.token.is_empty() {
            (S::InvalidLogin, String::new())
        } else {
            (S::InvalidToken, String::new())
        };
        Ok(Response::new(api::GetAuthTokenResponse {
            header: Some(self.0.header(r.header, received)),
            status: status as i32,
            token,
        }))
    }
}
