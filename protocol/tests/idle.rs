//! A server's idle timeout over real gRPC on loopback: a connection with
//! no call in flight is closed at the limit, and the client's channel
//! connects again for its next call, which succeeds.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use std::sync::{Arc, Mutex};

use protocol::incoming::{ConnectionInfo, Limits, guarded_with};
use protocol::pb::bench::transition_sink_client::TransitionSinkClient;
use protocol::pb::bench::transition_sink_server::{TransitionSink, TransitionSinkServer};
use protocol::pb::bench::{StreamSummary, TransitionMessage};
use tokio_stream::StreamExt;

/// Counts what it is sent; takes `hold` before answering; notes the
/// client's port of each call (a new port: a new connection).
#[derive(Debug, Clone)]
struct Sink {
    hold: Duration,
    ports: Arc<Mutex<Vec<u16>>>,
}

#[tonic::async_trait]
impl TransitionSink for Sink {
    async fn push(
        &self,
        request: tonic::Request<tonic::Streaming<TransitionMessage>>,
    ) -> Result<tonic::Response<StreamSummary>, tonic::Status> {
        let port = request
            .extensions()
            .get::<ConnectionInfo>()
            .and_then(|i| i.tcp.remote_addr())
            .map_or(0, |a| a.port());
        self.ports.lock().unwrap().push(port);
        let mut stream = request.into_inner();
        let mut received = 0;
        while let Some(m) = stream.next().await {
            m?;
            received += 1;
        }
        tokio::time::sleep(self.hold).await;
        Ok(tonic::Response::new(StreamSummary { received }))
    }
}

async fn push(client: &mut TransitionSinkClient<tonic::transport::Channel>) -> u64 {
    let one = tokio_stream::iter([TransitionMessage::default()]);
    client
        .push(one)
        .await
        .expect("answered")
        .into_inner()
        .received
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_connection_is_closed_and_the_next_call_connects_again() {
    let limits = Limits {
        idle_timeout: Duration::from_millis(300),
        ..Limits::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let incoming = guarded_with(listener, limits);
    let ports = Arc::new(Mutex::new(Vec::new()));
    tokio::spawn(
        protocol::channel::server()
            .add_service(TransitionSinkServer::new(Sink {
                // Longer than the idle limit: a call in flight keeps its
                // connection open.
                hold: Duration::from_millis(700),
                ports: ports.clone(),
            }))
            .serve_with_incoming(incoming),
    );
    let channel = protocol::channel::endpoint(&addr.to_string(), "http")
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut client = TransitionSinkClient::new(channel);
    assert_eq!(push(&mut client).await, 1, "a call longer than the limit");
    // Idle well past the limit: the server has closed the connection.
    tokio::time::sleep(Duration::from_millis(1_200)).await;
    assert_eq!(
        push(&mut client).await,
        1,
        "the next call, on a new connection"
    );
    assert_eq!(push(&mut client).await, 1, "and the one right after it");
    let ports = ports.lock().unwrap().clone();
    assert!(ports.iter().all(|p| *p != 0), "{ports:?}");
    assert_ne!(ports[0], ports[1], "the idle connection was closed");
    assert_eq!(ports[1], ports[2], "a connection in use is kept");
}
