//! The connections a server accepts, bounded: how many it holds at once,
//! how long a new one may take to open its HTTP/2 session, and what the
//! accept loop does when the process is out of file handles.
//!
//! A client that opens TCP connections and sends nothing would otherwise
//! hold a file handle each until the process has none left (20,000 idle
//! connections stopped the bridge from answering anyone, and its accept
//! loop spun on `EMFILE`). Here:
//! - a connection must send the 24 bytes of the HTTP/2 preface within
//!   [`HANDSHAKE_TIMEOUT`], or it is closed;
//! - at most [`MAX_CONNECTIONS`] are held; a new one beyond that closes
//!   the oldest connection still in its handshake (a client that has
//!   started talking keeps its connection), or is itself closed when
//!   every held connection is talking;
//! - an accept error (out of file handles) pauses accepting for
//!   [`ACCEPT_BACKOFF`] instead of retrying at once;
//! - every accepted socket gets TCP_NODELAY and TCP keepalive.
//!
//! After the handshake the server's HTTP/2 keepalive
//! ([`crate::channel::KEEPALIVE`]) drops a peer that stops answering, and
//! a connection with no call in flight for [`IDLE_TIMEOUT`] is closed (a
//! client's channel connects again on its next call). The calls are
//! counted by [`TrackCalls`], the layer [`crate::channel::server`] puts
//! around every service.

use std::collections::VecDeque;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::task::{Context, Poll, Waker};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Connections one server holds at once. Each holds a file handle and up
/// to [`crate::channel::CONNECTION_WINDOW_BYTES`] of buffered request
/// data; a run needs a few per actor.
pub const MAX_CONNECTIONS: usize = 128;

/// How long a new connection may take to send the HTTP/2 preface (with
/// TLS, its first 24 bytes; the TLS handshake has the same bound).
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// How long an established connection may stay without a call in flight
/// (checked when its peer next sends anything: at the latest with its
/// answer to the next keepalive ping).
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(300);

/// The HTTP/2 client preface's length, bytes.
const PREFACE_BYTES: usize = 24;

/// How long accepting pauses after an accept error.
pub const ACCEPT_BACKOFF: Duration = Duration::from_millis(50);

/// The bounds [`guarded_with`] keeps.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Connections held at once.
    pub max_connections: usize,
    /// How long a new connection may take to send its first 24 bytes.
    pub handshake_timeout: Duration,
    /// How long an established one may go without a call in flight.
    pub idle_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_connections: MAX_CONNECTIONS,
            handshake_timeout: HANDSHAKE_TIMEOUT,
            idle_timeout: IDLE_TIMEOUT,
        }
    }
}

/// The listener's connections as a stream for
/// `Server::serve_with_incoming_shutdown`, with the default [`Limits`].
pub fn guarded(listener: TcpListener) -> Incoming {
    guarded_with(listener, Limits::default())
}

/// [`guarded`] with other limits.
pub fn guarded_with(listener: TcpListener, limits: Limits) -> Incoming {
    Incoming {
        listener,
        table: Arc::new(Table {
            limits,
            ..Table::default()
        }),
        backoff: None,
        refused: 0,
        warned: None,
    }
}

/// What [`guarded`] returns.
#[derive(Debug)]
pub struct Incoming {
    listener: TcpListener,
    table: Arc<Table>,
    backoff: Option<Pin<Box<Sleep>>>,
    /// Connections refused since the last warning.
    refused: u64,
    warned: Option<std::time::Instant>,
}

/// How often the log says connections were refused, at most.
const WARN_EVERY: Duration = Duration::from_secs(5);

impl Incoming {
    /// Connections held now.
    pub fn held(&self) -> usize {
        self.table.held.load(Ordering::Relaxed)
    }
}

#[derive(Debug, Default)]
struct Table {
    limits: Limits,
    held: AtomicUsize,
    /// Connections still in their handshake, oldest first (some may have
    /// finished it or closed since; they are skipped).
    opening: Mutex<VecDeque<Weak<Opening>>>,
}

/// A connection's handshake state, shared with the table.
#[derive(Debug, Default)]
struct Opening {
    done: AtomicBool,
    evicted: AtomicBool,
    waker: Mutex<Option<Waker>>,
}

impl Table {
    /// Room for one more connection: free, or made by closing the oldest
    /// one still in its handshake.
    fn admit(self: &Arc<Self>) -> Option<Arc<Opening>> {
        let mut opening = self.opening.lock().unwrap_or_else(|p| p.into_inner());
        let max = self.limits.max_connections;
        if self.held.load(Ordering::Relaxed) >= max {
            let evicted = loop {
                match opening.pop_front() {
                    None => break false,
                    Some(w) => {
                        if let Some(o) = w.upgrade()
                            && !o.done.load(Ordering::Acquire)
                        {
                            o.evicted.store(true, Ordering::Release);
                            if let Some(w) =
                                o.waker.lock().unwrap_or_else(|p| p.into_inner()).take()
                            {
                                w.wake();
                            }
                            break true;
                        }
                    }
                }
            };
            // An evicted connection lets go of its slot when its task next
            // runs; until then an eighth more may be held, and no more.
            if !evicted || self.held.load(Ordering::Relaxed) >= max + max / 8 {
                return None;
            }
        }
        opening.retain(|w| w.strong_count() > 0);
        let o = Arc::new(Opening::default());
        opening.push_back(Arc::downgrade(&o));
        self.held.fetch_add(1, Ordering::Relaxed);
        Some(o)
    }
}

impl tokio_stream::Stream for Incoming {
    type Item = io::Result<Guarded>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        loop {
            if let Some(pause) = self.backoff.as_mut() {
                std::task::ready!(pause.as_mut().poll(cx));
                self.backoff = None;
            }
            match self.listener.poll_accept(cx) {
                Poll::Pending => return Poll::Pending,
                Poll::Ready(Err(e)) => {
                    tracing::warn!(
                        "cannot accept a connection ({e}); pausing {} ms",
                        ACCEPT_BACKOFF.as_millis()
                    );
                    self.backoff = Some(Box::pin(tokio::time::sleep(ACCEPT_BACKOFF)));
                }
                Poll::Ready(Ok((stream, peer))) => {
                    let Some(opening) = self.table.admit() else {
                        self.refused += 1;
                        if self.warned.is_none_or(|t| t.elapsed() >= WARN_EVERY) {
                            tracing::warn!(
                                "refused {} connection(s), the last from {peer}: {} held, at \
                                 most {} (silent ones are closed to make room)",
                                self.refused,
                                self.held(),
                                self.table.limits.max_connections
                            );
                            self.refused = 0;
                            self.warned = Some(std::time::Instant::now());
                        }
                        continue;
                    };
                    let _ = stream.set_nodelay(true);
                    let keepalive =
                        socket2::TcpKeepalive::new().with_time(crate::channel::KEEPALIVE);
                    let _ = socket2::SockRef::from(&stream).set_tcp_keepalive(&keepalive);
                    return Poll::Ready(Some(Ok(Guarded {
                        stream,
                        table: self.table.clone(),
                        opening: Some(opening),
                        timer: Box::pin(tokio::time::sleep(self.table.limits.handshake_timeout)),
                        read: 0,
                        activity: Arc::new(Activity::new()),
                    })));
                }
            }
        }
    }
}

/// An accepted connection that lets go of its slot when dropped.
#[derive(Debug)]
pub struct Guarded {
    stream: TcpStream,
    table: Arc<Table>,
    /// Until the preface has been read.
    opening: Option<Arc<Opening>>,
    /// The handshake's deadline until the preface has been read, then the
    /// idle timeout's.
    timer: Pin<Box<Sleep>>,
    read: usize,
    activity: Arc<Activity>,
}

impl Drop for Guarded {
    fn drop(&mut self) {
        self.table.held.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Guarded {
    /// The checks before a read: in the handshake, evicted or out of time;
    /// after it, idle too long.
    fn poll_checks(&mut self, cx: &mut Context<'_>) -> Result<(), io::Error> {
        let Some(opening) = &self.opening else {
            return self.poll_idle(cx);
        };
        *opening.waker.lock().unwrap_or_else(|p| p.into_inner()) = Some(cx.waker().clone());
        if opening.evicted.load(Ordering::Acquire) {
            return Err(io::Error::new(
                io::ErrorKind::ConnectionAborted,
                "closed to make room: the server holds its most connections",
            ));
        }
        if self.timer.as_mut().poll(cx).is_ready() {
            return Err(io::Error::new(
                io::ErrorKind::TimedOut,
                format!(
                    "no HTTP/2 preface within {} s",
                    self.table.limits.handshake_timeout.as_secs_f64()
                ),
            ));
        }
        Ok(())
    }

    /// The idle timeout's check: closed once no call has been in flight
    /// for the limit. The timer is set to wake the connection at the limit,
    /// so an idle connection is closed then, not when the next call
    /// arrives on it.
    fn poll_idle(&mut self, cx: &mut Context<'_>) -> Result<(), io::Error> {
        let limit = self.table.limits.idle_timeout;
        let left = match self.activity.idle_for() {
            None => limit,
            Some(idle) if idle >= limit => {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!("no call for {} s", limit.as_secs_f64()),
                ));
            }
            Some(idle) => limit - idle,
        };
        self.timer
            .as_mut()
            .reset(tokio::time::Instant::now() + left + Duration::from_millis(1));
        // Registers the wake-up; it cannot be due yet.
        let _ = self.timer.as_mut().poll(cx);
        Ok(())
    }
}

impl AsyncRead for Guarded {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        this.poll_checks(cx)?;
        let before = buf.filled().len();
        let polled = Pin::new(&mut this.stream).poll_read(cx, buf);
        if let Some(opening) = &this.opening {
            this.read += buf.filled().len() - before;
            if this.read >= PREFACE_BYTES {
                opening.done.store(true, Ordering::Release);
                this.opening = None;
            }
        }
        polled
    }
}

impl AsyncWrite for Guarded {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().stream).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

impl Connected for Guarded {
    type ConnectInfo = ConnectionInfo;

    fn connect_info(&self) -> ConnectionInfo {
        ConnectionInfo {
            tcp: self.stream.connect_info(),
            activity: self.activity.clone(),
        }
    }
}

/// A connection's calls: how many are in flight, and when the last one
/// began or ended.
#[derive(Debug)]
pub struct Activity {
    in_flight: AtomicUsize,
    last: Mutex<std::time::Instant>,
}

impl Activity {
    fn new() -> Self {
        Self {
            in_flight: AtomicUsize::new(0),
            last: Mutex::new(std::time::Instant::now()),
        }
    }

    fn touch(&self) {
        *self.last.lock().unwrap_or_else(|p| p.into_inner()) = std::time::Instant::now();
    }

    /// How long the connection has had no call in flight (`None` while
    /// one is).
    fn idle_for(&self) -> Option<Duration> {
        if self.in_flight.load(Ordering::Acquire) > 0 {
            return None;
        }
        Some(
            self.last
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .elapsed(),
        )
    }
}

/// What a request knows of its connection: tonic puts it in every
/// request's extensions (inside `TlsConnectInfo` over TLS).
#[derive(Debug, Clone)]
pub struct ConnectionInfo {
    /// The addresses.
    pub tcp: TcpConnectInfo,
    activity: Arc<Activity>,
}

fn activity_of(extensions: &tonic::codegen::http::Extensions) -> Option<Arc<Activity>> {
    extensions
        .get::<ConnectionInfo>()
        .or_else(|| {
            extensions
                .get::<tonic::transport::server::TlsConnectInfo<ConnectionInfo>>()
                .map(|t| t.get_ref())
        })
        .map(|i| i.activity.clone())
}

/// The layer that counts each connection's calls in flight, for the idle
/// timeout.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackCalls;

impl<S> tower_layer::Layer<S> for TrackCalls {
    type Service = Tracked<S>;

    fn layer(&self, inner: S) -> Tracked<S> {
        Tracked(inner)
    }
}

/// A service whose calls are counted on their connection.
#[derive(Debug, Clone)]
pub struct Tracked<S>(S);

impl<S, B> tower_service::Service<tonic::codegen::http::Request<B>> for Tracked<S>
where
    S: tower_service::Service<tonic::codegen::http::Request<B>>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = TrackedCall<S::Future>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, request: tonic::codegen::http::Request<B>) -> Self::Future {
        let call = activity_of(request.extensions()).map(InFlight::begin);
        TrackedCall {
            inner: Box::pin(self.0.call(request)),
            _call: call,
        }
    }
}

/// One call in flight on its connection, until dropped.
#[derive(Debug)]
struct InFlight(Arc<Activity>);

impl InFlight {
    fn begin(activity: Arc<Activity>) -> Self {
        activity.in_flight.fetch_add(1, Ordering::AcqRel);
        activity.touch();
        Self(activity)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.touch();
        self.0.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A call's future, counted until it is done.
pub struct TrackedCall<F> {
    inner: Pin<Box<F>>,
    _call: Option<InFlight>,
}

impl<F> std::fmt::Debug for TrackedCall<F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrackedCall").finish_non_exhaustive()
    }
}

impl<F: std::future::Future> std::future::Future for TrackedCall<F> {
    type Output = F::Output;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<F::Output> {
        self.inner.as_mut().poll(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncWriteExt;
    use tokio_stream::StreamExt;

    const QUICK: Limits = Limits {
        max_connections: 16,
        handshake_timeout: Duration::from_millis(200),
        idle_timeout: Duration::from_millis(600),
    };

    async fn listener() -> (Incoming, std::net::SocketAddr) {
        let l = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let addr = l.local_addr().expect("addr");
        (guarded_with(l, QUICK), addr)
    }

    /// Reads from an accepted connection until it ends or fails.
    async fn drain(mut c: Guarded) -> io::Result<usize> {
        use tokio::io::AsyncReadExt;
        let mut buf = [0u8; 64];
        let mut n = 0;
        loop {
            match c.read(&mut buf).await? {
                0 => return Ok(n),
                k => n += k,
            }
        }
    }

    /// A connection that has sent its preface, both ends.
    async fn opened(incoming: &mut Incoming, addr: std::net::SocketAddr) -> (TcpStream, Guarded) {
        let mut client = TcpStream::connect(addr).await.expect("connect");
        client
            .write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n")
            .await
            .expect("preface");
        let conn = incoming.next().await.expect("one").expect("accepted");
        (client, conn)
    }

    #[tokio::test]
    async fn a_silent_connection_is_closed_after_the_handshake_timeout() {
        let (mut incoming, addr) = listener().await;
        let _client = TcpStream::connect(addr).await.expect("connect");
        let conn = incoming.next().await.expect("one").expect("accepted");
        let err = drain(conn).await.expect_err("timed out");
        assert_eq!(err.kind(), io::ErrorKind::TimedOut, "{err}");
        assert_eq!(incoming.held(), 0);
    }

    #[tokio::test]
    async fn a_connection_that_sent_its_preface_is_kept() {
        let (mut incoming, addr) = listener().await;
        let (client, conn) = opened(&mut incoming, addr).await;
        let reader = tokio::spawn(drain(conn));
        tokio::time::sleep(QUICK.handshake_timeout * 2).await;
        assert!(!reader.is_finished(), "closed after its preface");
        drop(client);
        assert_eq!(reader.await.expect("joined").expect("read"), PREFACE_BYTES);
    }

    #[tokio::test]
    async fn a_connection_without_a_call_is_closed_after_the_idle_timeout() {
        let (mut incoming, addr) = listener().await;
        let (mut client, conn) = opened(&mut incoming, addr).await;
        let activity = conn.activity.clone();
        let reader = tokio::spawn(drain(conn));
        // A call in flight keeps it open past the timeout, whatever the
        // peer sends meanwhile (keepalive answers).
        let call = InFlight::begin(activity);
        for _ in 0..8 {
            tokio::time::sleep(QUICK.idle_timeout / 4).await;
            client.write_all(b"ping").await.expect("ping");
        }
        assert!(!reader.is_finished(), "closed with a call in flight");
        drop(call);
        // Closed at the limit with nothing sent: the timer wakes it.
        let err = tokio::time::timeout(QUICK.idle_timeout * 3, reader)
            .await
            .expect("closed in time")
            .expect("joined")
            .expect_err("idle");
        assert_eq!(err.kind(), io::ErrorKind::TimedOut, "{err}");
    }

    #[tokio::test]
    async fn beyond_the_limit_the_oldest_silent_connection_makes_room() {
        let (mut incoming, addr) = listener().await;
        let mut clients = Vec::new();
        let mut readers = Vec::new();
        for _ in 0..QUICK.max_connections {
            clients.push(TcpStream::connect(addr).await.expect("connect"));
            let conn = incoming.next().await.expect("one").expect("accepted");
            readers.push(tokio::spawn(drain(conn)));
        }
        assert_eq!(incoming.held(), QUICK.max_connections);
        clients.push(TcpStream::connect(addr).await.expect("connect"));
        let newest = incoming.next().await.expect("one").expect("admitted");
        let first = readers
            .remove(0)
            .await
            .expect("joined")
            .expect_err("evicted");
        assert_eq!(first.kind(), io::ErrorKind::ConnectionAborted, "{first}");
        assert_eq!(incoming.held(), QUICK.max_connections);
        assert!(readers.iter().all(|r| !r.is_finished()));
        drop(newest);
    }
}
