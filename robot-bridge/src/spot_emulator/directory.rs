//! `DirectoryService`: the services the emulator serves, each with its
//! authority; a name it does not serve is `STATUS_NONEXISTENT_SERVICE`.

use std::sync::Arc;

use spot_api::bosdyn::api;
use spot_api::client::{API_AUTHORITY, AUTH_AUTHORITY, services};
use tonic::{Request, Response, Status};

use super::Robot;

/// The service.
#[derive(Debug)]
pub struct Directory(pub Arc<Robot>);

/// What is served: the directory's name, the gRPC service, the authority.
pub const SERVED: &[(&str, &str, &str)] = &[
    (services::AUTH, "bosdyn.api.AuthService", AUTH_AUTHORITY),
    (
        services::DIRECTORY,
        "bosdyn.api.DirectoryService",
        API_AUTHORITY,
    ),
    (
        services::TIME_SYNC,
        "bosdyn.api.TimeSyncService",
        API_AUTHORITY,
    ),
    (services::LEASE, "bosdyn.api.LeaseService", API_AUTHORITY),
    (services::ESTOP, "bosdyn.api.EstopService", ESTOP_AUTHORITY),
    (services::POWER, "bosdyn.api.PowerService", API_AUTHORITY),
    (services::IMAGE, "bosdyn.api.ImageService", API_AUTHORITY),
    (
        services::ROBOT_COMMAND,
        "bosdyn.api.RobotCommandService",
        API_AUTHORITY,
    ),
    (
        services::ROBOT_STATE,
        "bosdyn.api.RobotStateService",
        API_AUTHORITY,
    ),
    (
        services::MANIPULATION,
        "bosdyn.api.ManipulationApiService",
        API_AUTHORITY,
    ),
    (
        services::GRAPH_NAV,
        "bosdyn.api.graph_nav.GraphNavService",
        API_AUTHORITY,
    ),
];

/// The e-stop's authority (a name of its own, as on the robot: the
/// client must route by the directory).
pub const ESTOP_AUTHORITY: &str = "estop.spot.robot";

fn entries() -> Vec<api::ServiceEntry> {
    SERVED
        .iter()
        .map(|(name, kind, authority)| api::ServiceEntry {
            name: (*name).to_owned(),
            service_type: Some(api::service_entry::ServiceType::Type((*kind).to_owned())),
            authority: (*authority).to_owned(),
            user_token_required: *name != services::AUTH,
            ..api::ServiceEntry::default()
        })
        .collect()
}

#[tonic::async_trait]
impl api::directory_service_server::DirectoryService for Directory {
    async fn get_service_entry(
        &self,
        request: Request<api::GetServiceEntryRequest>,
    ) -> Result<Response<api::GetServiceEntryResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        use api::get_service_entry_response::Status as S;
        let entry = entries().into_iter().find(|e| e.name == r.service_name);
        Ok(Response::new(api::GetServiceEntryResponse {
            header: Some(self.0.header(r.header, received)),
            status: if entry.is_some() {
                S::Ok
            } else {
                S::NonexistentService
            } as i32,
            service_entry: entry,
        }))
    }

    async fn list_service_entries(
        &self,
        request: Request<api::ListServiceEntriesRequest>,
    ) -> Result<Response<api::ListServiceEntriesResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        Ok(Response::new(api::ListServiceEntriesResponse {
            header: Some(self.0.header(r.header, received)),
            service_entries: entries(),
        }))
    }
}
