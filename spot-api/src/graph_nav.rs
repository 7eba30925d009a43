//! GraphNav localisation: the robot localised on its recorded map from
//! the nearest fiducial it sees, and where it is on the map (`seed`
//! frame) together with its kinematics at the same moment, from which a
//! bridge learns `seed_tform_vision`.

use nalgebra::Isometry3;

use crate::bosdyn::api::graph_nav as gn;
use crate::client::{Spot, SpotError, check_header, rpc, services, status_name};

const SERVICE: &str = "GraphNavService";

fn client(
    spot: &Spot,
) -> Result<gn::graph_nav_service_client::GraphNavServiceClient<crate::client::Authed>, SpotError> {
    Ok(gn::graph_nav_service_client::GraphNavServiceClient::new(
        spot.service(SERVICE, services::GRAPH_NAV)?,
    ))
}

/// Localises the robot on its map from the nearest fiducial in view.
pub async fn localize_at_fiducial(spot: &Spot) -> Result<(), SpotError> {
    use gn::set_localization_request::FiducialInit;
    let r = client(spot)?
        .set_localization(gn::SetLocalizationRequest {
            header: Some(spot.header()),
            initial_guess: Some(gn::Localization::default()),
            fiducial_init: FiducialInit::Nearest as i32,
            ..Default::default()
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    if r.status == gn::set_localization_response::Status::Ok as i32 {
        Ok(())
    } else {
        Err(SpotError::Refused {
            service: SERVICE,
            status: status_name(r.status, gn::set_localization_response::Status::as_str_name),
        })
    }
}

/// `seed_tform_vision`: the map's frame against the robot's vision frame
/// now (`None`: not localised).
pub async fn seed_tform_vision(spot: &Spot) -> Result<Option<Isometry3<f64>>, SpotError> {
    let r = client(spot)?
        .get_localization_state(gn::GetLocalizationStateRequest {
            header: Some(spot.header()),
            ..Default::default()
        })
        .await
        .map_err(rpc(SERVICE))?
        .into_inner();
    check_header(SERVICE, r.header.as_ref())?;
    let Some(seed_body) = r
        .localization
        .as_ref()
        .filter(|l| !l.waypoint_id.is_empty())
        .and_then(|l| l.seed_tform_body.as_ref())
    else {
        return Ok(None);
    };
    let vision_body = r
        .robot_kinematics
        .as_ref()
        .and_then(|k| k.transforms_snapshot.as_ref())
        .and_then(|s| crate::frames::tform(s, "vision", "body"))
        .ok_or_else(|| SpotError::Refused {
            service: SERVICE,
            status: "the localisation came without the body in the vision frame".to_owned(),
        })?;
    Ok(Some(crate::frames::iso(seed_body) * vision_body.inverse()))
}
