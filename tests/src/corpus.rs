//! Bad-input corpora for the servers: each case's answer checked (the
//! status code, the field its message names, a message short whatever the
//! input's size), every failure listed at the end rather than the first
//! one alone, and raw bytes sent where a protobuf message belongs.

use bytes::{Buf, BufMut};
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::{Code, Status};

/// The longest error message a server may answer with: a megabyte name
/// must not come back whole.
pub const MAX_MESSAGE_BYTES: usize = 512;

/// The answers of a corpus, checked as they come.
#[derive(Debug, Default)]
pub struct Corpus {
    names: Vec<String>,
    failures: Vec<String>,
}

impl Corpus {
    /// An empty corpus.
    pub fn new() -> Self {
        Self::default()
    }

    /// Case `name`: refused with `code`, its message naming `names`.
    pub fn refused<T: std::fmt::Debug>(
        &mut self,
        name: &str,
        answer: Result<tonic::Response<T>, Status>,
        code: Code,
        names: &str,
    ) {
        self.refused_status(name, answer.map(|r| r.into_inner()), code, names);
    }

    /// As [`Corpus::refused`], for an answer already unwrapped.
    pub fn refused_status<T: std::fmt::Debug>(
        &mut self,
        name: &str,
        answer: Result<T, Status>,
        code: Code,
        names: &str,
    ) {
        assert!(
            !self.names.iter().any(|n| n == name),
            "case {name:?} appears twice"
        );
        self.names.push(name.to_owned());
        match answer {
            Ok(reply) => self
                .failures
                .push(format!("{name}: answered {reply:?}, not {code:?}")),
            Err(s) if s.code() != code => self.failures.push(format!(
                "{name}: {:?} ({:?}), not {code:?}",
                s.code(),
                s.message()
            )),
            Err(s) if !s.message().contains(names) => self
                .failures
                .push(format!("{name}: {:?} does not name {names:?}", s.message())),
            Err(s) if s.message().len() > MAX_MESSAGE_BYTES => self
                .failures
                .push(format!("{name}: a message of {} bytes", s.message().len())),
            Err(_) => {}
        }
    }

    /// Cases so far.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether no case has run.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Panics with every failed case, or when fewer than `at_least` ran.
    pub fn finish(self, at_least: usize) {
        assert!(
            self.failures.is_empty(),
            "{} of {} cases failed:\n{}",
            self.failures.len(),
            self.names.len(),
            self.failures.join("\n")
        );
        assert!(
            self.names.len() >= at_least,
            "{} cases, fewer than {at_least}",
            self.names.len()
        );
    }
}

/// Sends `body` as the request of the gRPC method `path`
/// (`/package.Service/Method`) with the bearer `token` if any: what a
/// client that does not speak the protocol's protobuf sends. The reply's
/// bytes, or the status.
pub async fn raw_call(
    addr: &str,
    path: &'static str,
    body: Vec<u8>,
    token: Option<&str>,
) -> Result<Vec<u8>, Status> {
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .map_err(|e| Status::unavailable(e.to_string()))?
        .connect()
        .await
        .map_err(|e| Status::unavailable(e.to_string()))?;
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready()
        .await
        .map_err(|e| Status::unavailable(e.to_string()))?;
    let mut request = tonic::Request::new(body);
    if let Some(t) = token {
        let value = format!("Bearer {t}")
            .parse()
            .map_err(|_| Status::invalid_argument("token"))?;
        request.metadata_mut().insert("authorization", value);
    }
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(path);
    grpc.unary(request, path, Raw).await.map(|r| r.into_inner())
}

/// A codec of raw bytes both ways.
#[derive(Debug, Clone, Copy, Default)]
struct Raw;

impl Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;

    fn encoder(&mut self) -> Raw {
        Raw
    }

    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = Status;

    fn encode(&mut self, item: Vec<u8>, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        buf.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        Ok(Some(buf.copy_to_bytes(buf.remaining()).to_vec()))
    }
}

/// Bytes that are no protobuf message: a field tag of wire type 7, which
/// does not exist.
pub const GARBAGE: &[u8] = &[0x0f, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01, 0x02];
