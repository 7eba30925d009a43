//! `TimeSyncService`: each client gets a clock identifier; each round
//! that reports the previous round's four timestamps is a sample, and
//! after `time_sync_samples` of them the estimate with the shortest round
//! trip is OK (before: `STATUS_MORE_SAMPLES_NEEDED`). The robot's clock is
//! this machine's plus the behaviour's skew.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use spot_api::bosdyn::api;
use spot_api::time::{RoundTrip, duration_from_nanos};
use tonic::{Request, Response, Status};

use super::Robot;

/// The samples of each clock identifier.
#[derive(Debug, Default)]
pub struct Clocks(Mutex<HashMap<String, Samples>>);

/// One client's samples.
#[derive(Debug, Default, Clone, Copy)]
pub struct Samples {
    count: u32,
    best: Option<RoundTrip>,
}

impl Samples {
    fn estimate(&self) -> Option<api::TimeSyncEstimate> {
        self.best.map(|b| api::TimeSyncEstimate {
            round_trip_time: Some(duration_from_nanos(b.round_trip())),
            clock_skew: Some(duration_from_nanos(b.skew())),
        })
    }
}

/// The service.
#[derive(Debug)]
pub struct TimeSync(pub Arc<Robot>);

#[tonic::async_trait]
impl api::time_sync_service_server::TimeSyncService for TimeSync {
    async fn time_sync_update(
        &self,
        request: Request<api::TimeSyncUpdateRequest>,
    ) -> Result<Response<api::TimeSyncUpdateResponse>, Status> {
        let received = self.0.now_ns();
        let r = request.into_inner();
        let id = if r.clock_identifier.is_empty() {
            format!("clock-{:016x}", rand::random::<u64>())
        } else {
            r.clock_identifier.clone()
        };
        let samples = {
            let mut clocks = self
                .0
                .clocks
                .0
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            if !r.clock_identifier.is_empty() && !clocks.contains_key(&id) {
                return Err(Status::invalid_argument(format!(
                    "clock identifier {id:?} was not given by this robot"
                )));
            }
            let s = clocks.entry(id.clone()).or_default();
            if let Some(trip) = r
                .previous_round_trip
                .as_ref()
                .and_then(spot_api::client::round_trip)
            {
                s.count += 1;
                if s.best.is_none_or(|b| trip.round_trip() < b.round_trip()) {
                    s.best = Some(trip);
                }
            }
            *s
        };
        use api::time_sync_state::Status as S;
        let ready = samples.count >= self.0.behaviour.time_sync_samples;
        let state = api::TimeSyncState {
            best_estimate: if ready { samples.estimate() } else { None },
            status: if ready { S::Ok } else { S::MoreSamplesNeeded } as i32,
            measurement_time: Some(spot_api::time::from_nanos(received)),
        };
        Ok(Response::new(api::TimeSyncUpdateResponse {
            header: Some(self.0.header(r.header, received)),
            previous_estimate: samples.estimate(),
            state: Some(state),
            clock_identifier: id,
        }))
    }
}
