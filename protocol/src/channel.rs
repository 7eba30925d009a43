//! How every gRPC link of the workspace is set up: the message-size
//! limits of each protocol, the HTTP/2 windows sized for megabyte RGB-D
//! images, TCP_NODELAY, and a connect timeout. Clients build their
//! channel with [`endpoint`], servers start from [`server`].

use std::time::Duration;

use tonic::transport::{Endpoint, Server};

/// Largest robot-protocol message, bytes (an observation with both front
/// cameras at 256 px is about 1.3 MB).
pub const ROBOT_MAX_MESSAGE_BYTES: usize = 16 << 20;

/// Largest reward-protocol message, bytes (several RGB-D frames).
pub const REWARD_MAX_MESSAGE_BYTES: usize = 32 << 20;

/// HTTP/2 stream window: one 256 px RGB-D frame fits without a
/// window update in between.
pub const STREAM_WINDOW_BYTES: u32 = 4 << 20;

/// HTTP/2 connection window: two streams' worth.
pub const CONNECTION_WINDOW_BYTES: u32 = 8 << 20;

/// How long a client waits for the TCP connection.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// Why an address cannot become a channel.
#[derive(Debug, thiserror::Error)]
#[error("{addr:?} is not a usable address: {source}")]
pub struct EndpointError {
    /// The address as given.
    pub addr: String,
    /// What tonic said.
    pub source: tonic::transport::Error,
}

/// The tuned endpoint for `addr` (`host:port`, or a URI with its scheme;
/// a bare address gets `default_scheme`). Connecting is the caller's:
/// eagerly with `.connect()`, lazily with `.connect_lazy()`, with TLS
/// settings added first where the link needs them.
pub fn endpoint(addr: &str, default_scheme: &str) -> Result<Endpoint, EndpointError> {
    let uri = if addr.contains("://") {
        addr.to_owned()
    } else {
        format!("{default_scheme}://{addr}")
    };
    let endpoint = Endpoint::from_shared(uri).map_err(|source| EndpointError {
        addr: addr.to_owned(),
        source,
    })?;
    Ok(endpoint
        .connect_timeout(CONNECT_TIMEOUT)
        .tcp_nodelay(true)
        .initial_stream_window_size(Some(STREAM_WINDOW_BYTES))
        .initial_connection_window_size(Some(CONNECTION_WINDOW_BYTES)))
}

/// Calls one connection may have in flight at once: a client that sends
/// calls and never reads their answers holds at most this many.
pub const MAX_STREAMS_PER_CONNECTION: u32 = 32;

/// How often a server pings an idle connection, and how long it waits for
/// the answer before it drops the connection.
pub const KEEPALIVE: Duration = Duration::from_secs(20);

/// A server builder with the same windows as [`endpoint`], a bound on
/// the calls in flight per connection, and an HTTP/2 keepalive that drops
/// a peer that has gone away. Serve it with
/// [`crate::incoming::guarded`], which bounds the connections and sets
/// TCP keepalive on each; its layer counts each connection's calls for the
/// idle timeout.
pub fn server() -> Server<tower_layer::Stack<crate::incoming::TrackCalls, tower_layer::Identity>> {
    Server::builder()
        .initial_stream_window_size(Some(STREAM_WINDOW_BYTES))
        .initial_connection_window_size(Some(CONNECTION_WINDOW_BYTES))
        .max_concurrent_streams(Some(MAX_STREAMS_PER_CONNECTION))
        .concurrency_limit_per_connection(MAX_STREAMS_PER_CONNECTION as usize)
        .http2_keepalive_interval(Some(KEEPALIVE))
        .http2_keepalive_timeout(Some(KEEPALIVE))
        .layer(crate::incoming::TrackCalls)
}

/// Why a server will not listen where it was asked to.
#[derive(Debug, thiserror::Error)]
#[error(
    "refusing to listen on {addr} without a token: every process on the network could \
     call it; pass --token-file (and TLS), or listen on a loopback address (127.0.0.1)"
)]
pub struct OpenListenError {
    /// The address asked for.
    pub addr: std::net::SocketAddr,
}

/// Refuses a listening address beyond loopback unless calls need a token.
pub fn refuse_open_listen(
    addr: std::net::SocketAddr,
    has_token: bool,
) -> Result<(), OpenListenError> {
    if addr.ip().is_loopback() || has_token {
        Ok(())
    } else {
        Err(OpenListenError { addr })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bare_addresses_get_the_default_scheme() {
        let e = endpoint("127.0.0.1:50061", "http").expect("address");
        assert_eq!(e.uri().to_string(), "http://127.0.0.1:50061/");
        let e = endpoint("https://localhost:9", "http").expect("uri");
        assert_eq!(e.uri().scheme_str(), Some("https"));
    }

    #[test]
    fn only_loopback_listens_without_a_token() {
        let at = |a: &str| a.parse::<std::net::SocketAddr>().expect("address");
        assert!(refuse_open_listen(at("127.0.0.1:50061"), false).is_ok());
        assert!(refuse_open_listen(at("[::1]:50061"), false).is_ok());
        assert!(refuse_open_listen(at("0.0.0.0:50061"), true).is_ok());
        let e = refuse_open_listen(at("0.0.0.0:50061"), false).expect_err("open");
        assert!(
            e.to_string().contains("0.0.0.0:50061 without a token"),
            "{e}"
        );
        assert!(refuse_open_listen(at("192.168.1.20:1"), false).is_err());
    }

    #[test]
    fn a_bad_address_is_named() {
        let err = endpoint("not an address", "http").expect_err("spaces");
        assert!(err.to_string().contains("\"not an address\""), "{err}");
    }
}
