//! Bearer tokens on every gRPC link that can move a robot or score one:
//! the server's check ([`TokenCheck`]), the client's stamp ([`Bearer`]),
//! and the token files both read ([`read_token_file`]). A token travels as
//! `authorization: Bearer <token>`; over anything but loopback it belongs
//! inside TLS.

use std::path::{Path, PathBuf};

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Status};

/// A channel whose every call carries the client's [`Bearer`] token.
pub type Authed = InterceptedService<Channel, Bearer>;

/// Why a token cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    /// The file could not be read.
    #[error("cannot read the token file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file holds nothing but white space.
    #[error("the token file {path} is empty")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The token cannot travel in an HTTP header (a control character, say).
    #[error("the token in {path} is not a valid header value (printable ASCII only)")]
    NotAscii {
        /// Where it came from.
        path: PathBuf,
    },
}

/// The token in `path`, white space around it trimmed.
pub fn read_token_file(path: &Path) -> Result<String, TokenError> {
    let text = std::fs::read_to_string(path).map_err(|source| TokenError::Read {
        path: path.to_owned(),
        source,
    })?;
    let token = text.trim();
    if token.is_empty() {
        return Err(TokenError::Empty {
            path: path.to_owned(),
        });
    }
    if !token.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(TokenError::NotAscii {
            path: path.to_owned(),
        });
    }
    Ok(token.to_owned())
}

/// Why a TLS identity cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("cannot read the TLS {what} {path}: {source}")]
pub struct TlsFileError {
    /// "certificate" or "key".
    pub what: &'static str,
    /// The file.
    pub path: PathBuf,
    /// What the OS said.
    pub source: std::io::Error,
}

/// Makes aws-lc-rs the process's TLS crypto provider, once (later calls
/// and a provider already chosen are left as they are). Every TLS server
/// and client here calls it first: with more than one provider built in
/// (a dependency may bring ring), rustls would choose none.
pub fn tls_crypto() {
    let _ = rustls::crypto::aws_lc_rs::default_provider().install_default();
}

/// A server's TLS settings from its PEM certificate and key, with the
/// handshake bounded by [`crate::incoming::HANDSHAKE_TIMEOUT`]. Whether
/// the pair is usable is the server builder's check
/// (`Server::tls_config`), made before the server says it listens.
pub fn server_tls(
    cert: &Path,
    key: &Path,
) -> Result<tonic::transport::ServerTlsConfig, TlsFileError> {
    let read = |what, path: &Path| {
        std::fs::read(path).map_err(|source| TlsFileError {
            what,
            path: path.to_owned(),
            source,
        })
    };
    Ok(server_tls_pem(
        read("certificate", cert)?,
        read("key", key)?,
    ))
}

/// A server's TLS settings from its PEM certificate and key in memory
/// (a certificate made at start, as the Spot emulator's), with the
/// handshake bounded as [`server_tls`]'s.
pub fn server_tls_pem(
    cert: impl AsRef<[u8]>,
    key: impl AsRef<[u8]>,
) -> tonic::transport::ServerTlsConfig {
    tls_crypto();
    tonic::transport::ServerTlsConfig::new()
        .identity(tonic::transport::Identity::from_pem(cert, key))
        .timeout(crate::incoming::HANDSHAKE_TIMEOUT)
}

/// The client side: stamps `authorization: Bearer <token>` on every call
/// (none: stamps nothing, for servers that need no token).
#[derive(Debug, Clone, Default)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl Bearer {
    /// No token.
    pub fn none() -> Self {
        Self(None)
    }

    /// The token in `path` (none: no token).
    pub fn from_file(path: Option<&Path>) -> Result<Self, TokenError> {
        let Some(path) = path else {
            return Ok(Self::none());
        };
        let token = read_token_file(path)?;
        let value = format!("Bearer {token}")
            .parse()
            .map_err(|_| TokenError::NotAscii {
                path: path.to_owned(),
            })?;
        Ok(Self(Some(value)))
    }

    /// `token` itself (tests, and callers that hold it already).
    pub fn token(token: &str) -> Result<Self, TokenError> {
        format!("Bearer {token}")
            .parse()
            .map(|v| Self(Some(v)))
            .map_err(|_| TokenError::NotAscii {
                path: PathBuf::from("<token>"),
            })
    }

    /// `channel` with this token on every call.
    pub fn on(&self, channel: Channel) -> Authed {
        InterceptedService::new(channel, self.clone())
    }
}

/// Why a client cannot be set up to reach a server.
#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    /// The token file.
    #[error(transparent)]
    Token(#[from] TokenError),
    /// The CA file could not be read.
    #[error("cannot read the CA certificate {path}: {source}")]
    Ca {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The address, or TLS settings tonic refused.
    #[error("{addr:?}: {reason}")]
    Endpoint {
        /// The address as given.
        addr: String,
        /// What is wrong.
        reason: String,
    },
}

/// How a client reaches one server: the bearer token its calls carry and,
/// where the server speaks TLS, the CA certificate that signed the
/// server's (PEM; the server's certificate must name the address's host).
#[derive(Debug, Clone, Default)]
pub struct ClientAccess {
    /// The token.
    pub bearer: Bearer,
    /// The CA, PEM; none: plain HTTP/2.
    pub ca_pem: Option<Vec<u8>>,
}

impl From<Bearer> for ClientAccess {
    fn from(bearer: Bearer) -> Self {
        Self {
            bearer,
            ca_pem: None,
        }
    }
}

impl ClientAccess {
    /// No token, no TLS.
    pub fn none() -> Self {
        Self::default()
    }

    /// The token in `token` and the CA in `ca`, either optional.
    pub fn from_files(token: Option<&Path>, ca: Option<&Path>) -> Result<Self, AccessError> {
        let bearer = Bearer::from_file(token)?;
        let ca_pem = ca
            .map(|path| {
                std::fs::read(path).map_err(|source| AccessError::Ca {
                    path: path.to_owned(),
                    source,
                })
            })
            .transpose()?;
        Ok(Self { bearer, ca_pem })
    }

    /// The tuned endpoint for `addr` ([`crate::channel::endpoint`]): over
    /// TLS (`https`) when a CA is set.
    pub fn endpoint(&self, addr: &str) -> Result<tonic::transport::Endpoint, AccessError> {
        let fail = |reason: String| AccessError::Endpoint {
            addr: addr.to_owned(),
            reason,
        };
        let Some(ca) = &self.ca_pem else {
            return crate::channel::endpoint(addr, "http").map_err(|e| fail(e.source.to_string()));
        };
        tls_crypto();
        let tls = tonic::transport::ClientTlsConfig::new()
            .ca_certificate(tonic::transport::Certificate::from_pem(ca));
        crate::channel::endpoint(addr, "https")
            .map_err(|e| fail(e.source.to_string()))?
            .tls_config(tls)
            .map_err(|e| fail(format!("unusable TLS settings: {e}")))
    }

    /// `channel` with this access's token on every call.
    pub fn on(&self, channel: Channel) -> Authed {
        self.bearer.on(channel)
    }
}

impl Interceptor for Bearer {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            request.metadata_mut().insert("authorization", v.clone());
        }
        Ok(request)
    }
}

/// The server side: checks `authorization: Bearer <token>` on every call
/// when a token is set (none: every call passes). The answer to a wrong
/// token never echoes what was sent.
#[derive(Debug, Clone)]
pub struct TokenCheck {
    expected: Option<String>,
}

impl TokenCheck {
    /// Requires `token` (none: every call passes).
    pub fn new(token: Option<String>) -> Self {
        Self {
            expected: token.map(|t| format!("Bearer {t}")),
        }
    }
}

impl Interceptor for TokenCheck {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else {
            return Ok(request);
        };
        match request.metadata().get("authorization").map(|v| v.to_str()) {
            Some(Ok(got)) if constant_time_eq(got.as_bytes(), expected.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated("authorization: wrong bearer token")),
            None => Err(Status::unauthenticated(
                "authorization: this server needs a bearer token",
            )),
        }
    }
}

/// Equality whose time does not depend on where the inputs first differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Who may call a server: the command-line flags every server of the
/// project takes (`#[command(flatten)]`).
#[cfg(feature = "clap")]
#[derive(clap::Args, Debug, Clone, Default)]
pub struct AccessArgs {
    /// File holding the bearer token every call must carry (required to
    /// listen beyond loopback).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// TLS certificate (PEM), with --tls-key.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM), with --tls-cert.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

#[cfg(feature = "clap")]
impl AccessArgs {
    /// The token of `--token-file`, read ([`read_token_file`]).
    pub fn token(&self) -> Result<Option<String>, TokenError> {
        self.token_file.as_deref().map(read_token_file).transpose()
    }

    /// The TLS identity of `--tls-cert` and `--tls-key`, loaded
    /// ([`server_tls`]).
    pub fn tls(&self) -> Result<Option<tonic::transport::ServerTlsConfig>, TlsFileError> {
        match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => server_tls(cert, key).map(Some),
            _ => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(auth: Option<&str>) -> Request<()> {
        let mut r = Request::new(());
        if let Some(a) = auth {
            r.metadata_mut()
                .insert("authorization", a.parse().expect("ascii"));
        }
        r
    }

    #[test]
    fn the_check_takes_the_right_token_only() {
        let mut check = TokenCheck::new(Some("s3cret".into()));
        assert!(check.call(request(Some("Bearer s3cret"))).is_ok());
        let wrong = check.call(request(Some("Bearer s3creT"))).unwrap_err();
        assert_eq!(wrong.code(), tonic::Code::Unauthenticated);
        assert!(!wrong.message().contains("s3cre"), "{}", wrong.message());
        let none = check.call(request(None)).unwrap_err();
        assert!(none.message().contains("needs a bearer token"));
        assert!(TokenCheck::new(None).call(request(None)).is_ok());
    }

    #[test]
    fn the_stamp_passes_the_check() {
        let mut bearer = Bearer::token("s3cret").expect("ascii");
        let stamped = bearer.call(Request::new(())).expect("stamps");
        assert!(TokenCheck::new(Some("s3cret".into())).call(stamped).is_ok());
        let bare = Bearer::none().call(Request::new(())).expect("passes");
        assert!(bare.metadata().get("authorization").is_none());
    }

    #[test]
    fn token_files_are_read_trimmed_and_checked() {
        let dir = std::env::temp_dir().join(format!("auth-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let good = dir.join("good");
        std::fs::write(&good, "  abc123\n").expect("write");
        assert_eq!(read_token_file(&good).expect("reads"), "abc123");
        let empty = dir.join("empty");
        std::fs::write(&empty, " \n").expect("write");
        let e = read_token_file(&empty).unwrap_err().to_string();
        assert_eq!(e, format!("the token file {} is empty", empty.display()));
        let ctrl = dir.join("ctrl");
        std::fs::write(&ctrl, "ab\u{7}c").expect("write");
        assert!(read_token_file(&ctrl).is_err());
        let missing = dir.join("missing");
        assert!(
            read_token_file(&missing)
                .unwrap_err()
                .to_string()
                .contains("cannot read the token file")
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
