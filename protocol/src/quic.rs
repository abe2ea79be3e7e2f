//! QUIC endpoints with mutual TLS, and the control stream's framing.
//!
//! Both sides present a certificate issued by the project CA and verify the
//! other's against it; nothing here turns verification off. The transport
//! settings are chosen for teleoperation:
//!
//! - keep-alive every [`KEEP_ALIVE`], so a quiet link still proves it lives;
//! - idle timeout [`IDLE_TIMEOUT`]: a dead link closes the session in
//!   seconds. The robot does not wait for it: its watchdog stops the base
//!   after `command_timeout` (≤ 200 ms) without a command;
//! - a small datagram send buffer ([`DATAGRAM_SEND_BUFFER`]): under
//!   congestion quinn drops the *oldest* queued datagram, so a backlog of
//!   stale commands never builds up (quinn#1359);
//! - two streams at a time at most: the operator's bidirectional control
//!   stream and one of the robot's unidirectional view bursts
//!   ([`write_view`], [`read_view`]), each with a window that holds one
//!   message of its kind and then some, so a peer can make us buffer
//!   [`STREAM_WINDOW`] per stream and [`CONNECTION_WINDOW`] in all, and we
//!   hold at most [`CONNECTION_WINDOW`] unacknowledged for it, no more.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use quinn::crypto::rustls::{QuicClientConfig, QuicServerConfig};
use rustls::RootCertStore;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::certs;
use crate::codec::{self, DecodeError, EncodeError};
use crate::netem::{ImpairedSocket, ImpairmentHandle, LinkImpairment};
use crate::robot_to_operator::{InvalidView, View};

/// Keep-alive interval.
pub const KEEP_ALIVE: Duration = Duration::from_millis(250);
/// A connection with no packet from the peer for this long is closed.
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(3);
/// Datagram send buffer (bytes): a few feedbacks or commands, no more.
pub const DATAGRAM_SEND_BUFFER: usize = 4 * 1024;
/// Datagram receive buffer (bytes).
pub const DATAGRAM_RECEIVE_BUFFER: usize = 64 * 1024;
/// Receive window of each stream (bytes): four control messages, or one
/// view burst (a scene and a frame) with room to spare.
pub const STREAM_WINDOW: u32 = 64 * 1024;
/// Receive window of the whole connection (bytes): both streams full.
pub const CONNECTION_WINDOW: u32 = 2 * STREAM_WINDOW;

// A whole framed view message must fit its stream's window, or a frame
// could never be delivered.
const _: () = assert!(4 + crate::MAX_VIEW_BYTES <= STREAM_WINDOW as usize);

/// A peer's certificate, key and the CA it trusts.
#[derive(Debug)]
pub struct Identity {
    chain: Vec<CertificateDer<'static>>,
    key: PrivateKeyDer<'static>,
    roots: RootCertStore,
}

impl Clone for Identity {
    fn clone(&self) -> Self {
        Identity {
            chain: self.chain.clone(),
            key: self.key.clone_key(),
            roots: self.roots.clone(),
        }
    }
}

/// TLS or QUIC setup failed.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A PEM file is missing or unreadable.
    #[error("cannot read {path}: {source} (create certificates with `robot-daemon certs init --out DIR`)")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A PEM file holds no usable certificate or key.
    #[error("{what}: {detail}")]
    Pem {
        /// Which file or input.
        what: String,
        /// What was wrong.
        detail: String,
    },
    /// rustls refused the configuration.
    #[error("TLS configuration: {0}")]
    Rustls(#[from] rustls::Error),
    /// The client verifier could not be built.
    #[error("client verifier: {0}")]
    Verifier(#[from] rustls::server::VerifierBuilderError),
    /// quinn refused the TLS configuration.
    #[error("QUIC TLS: {0}")]
    Quic(String),
    /// The UDP socket could not be bound.
    #[error("cannot bind UDP {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// What the OS said.
        source: std::io::Error,
    },
}

impl Identity {
    /// Loads peer `name` from a directory made by [`certs::init_dir`].
    pub fn load(dir: &Path, name: &str) -> Result<Identity, TlsError> {
        let read = |path: PathBuf| std::fs::read(&path).map_err(|source| TlsError::Read { path, source });
        let ca = read(certs::ca_path(dir))?;
        let cert = read(certs::cert_path(dir, name))?;
        let key = read(certs::key_path(dir, name))?;
        Identity::from_pem(&ca, &cert, &key)
    }

    /// An identity from PEM bytes: the CA certificate(s), the peer's
    /// certificate chain and its private key.
    pub fn from_pem(ca: &[u8], cert: &[u8], key: &[u8]) -> Result<Identity, TlsError> {
        let pem = |what: &str, detail: String| TlsError::Pem {
            what: what.into(),
            detail,
        };
        let mut roots = RootCertStore::empty();
        for c in CertificateDer::pem_slice_iter(ca) {
            let c = c.map_err(|e| pem("CA certificate", e.to_string()))?;
            roots.add(c).map_err(|e| pem("CA certificate", e.to_string()))?;
        }
        if roots.is_empty() {
            return Err(pem("CA certificate", "no certificate in the PEM".into()));
        }
        let chain = CertificateDer::pem_slice_iter(cert)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| pem("certificate", e.to_string()))?;
        if chain.is_empty() {
            return Err(pem("certificate", "no certificate in the PEM".into()));
        }
        let key = PrivateKeyDer::from_pem_slice(key).map_err(|e| pem("private key", e.to_string()))?;
        Ok(Identity { chain, key, roots })
    }

    /// An identity issued by `ca` for `name`, in memory (the demo's).
    pub fn issued(ca: &certs::Authority, name: &str) -> Result<Identity, Box<dyn std::error::Error + Send + Sync>> {
        let pair = ca.issue(name)?;
        Ok(Identity::from_pem(
            ca.cert_pem().as_bytes(),
            pair.cert.as_bytes(),
            pair.key.as_bytes(),
        )?)
    }

    /// The QUIC server side: presents this certificate and requires one from
    /// the peer, issued by the same CA.
    pub fn server_config(&self) -> Result<quinn::ServerConfig, TlsError> {
        let provider = provider();
        let verifier =
            rustls::server::WebPkiClientVerifier::builder_with_provider(Arc::new(self.roots.clone()), provider.clone())
                .build()?;
        let mut tls = rustls::ServerConfig::builder_with_provider(provider)
            .with_protocol_versions(&[&rustls::version::TLS13])?
            .with_client_cert_verifier(verifier)
            .with_single_cert(self.chain.clone(), self.key.clone_key())?;
        tls.alpn_protocols = vec![crate::ALPN.to_vec()];
        tls.max_early_data_size = 0;
        let crypto = QuicServerConfig::try_from(tls).map_err(|e| TlsError::Quic(e.to_string()))?;
        let mut config = quinn::ServerConfig::with_crypto(Arc::new(crypto));
        config.transport_config(Arc::new(transport()));
        config.migration(true);
        Ok(config)
    }

    /// The QUIC client side: verifies the server against the CA and the name
    /// it is dialled by, and presents this certificate.
    pub fn client_config(&self) -> Result<quinn::ClientConfig, TlsError> {
        let provider = provider();
        let mut tls = rustls::ClientConfig::builder_with_provider(provider)
            .with_protocol_versions(&[&rustls::version::TLS13])?
            .with_root_certificates(self.roots.clone())
            .with_client_auth_cert(self.chain.clone(), self.key.clone_key())?;
        tls.alpn_protocols = vec![crate::ALPN.to_vec()];
        let crypto = QuicClientConfig::try_from(tls).map_err(|e| TlsError::Quic(e.to_string()))?;
        let mut config = quinn::ClientConfig::new(Arc::new(crypto));
        config.transport_config(Arc::new(transport()));
        Ok(config)
    }

    /// An endpoint on `bind` that can both accept and dial.
    pub fn endpoint(&self, bind: SocketAddr) -> Result<quinn::Endpoint, TlsError> {
        let socket = std::net::UdpSocket::bind(bind).map_err(|source| TlsError::Bind { addr: bind, source })?;
        let runtime = quinn::default_runtime()
            .ok_or_else(|| TlsError::Quic("no async runtime: call from inside tokio".into()))?;
        let mut endpoint = quinn::Endpoint::new(
            quinn::EndpointConfig::default(),
            Some(self.server_config()?),
            socket,
            runtime,
        )
        .map_err(|source| TlsError::Bind { addr: bind, source })?;
        endpoint.set_default_client_config(self.client_config()?);
        Ok(endpoint)
    }

    /// [`Identity::endpoint`] with its datagrams passed through
    /// `impairment` ([`ImpairedSocket`]), and a handle on the impairment's
    /// counts. With no impairment either way it is the plain endpoint and
    /// the handle is `None`: nothing is copied, no task runs. Call inside
    /// tokio.
    pub fn endpoint_impaired(
        &self,
        bind: SocketAddr,
        impairment: &LinkImpairment,
    ) -> Result<(quinn::Endpoint, Option<ImpairmentHandle>), TlsError> {
        if impairment.is_none() {
            return Ok((self.endpoint(bind)?, None));
        }
        let bind_error = |source| TlsError::Bind { addr: bind, source };
        let socket = std::net::UdpSocket::bind(bind).map_err(bind_error)?;
        let (socket, handle) = ImpairedSocket::new(socket, impairment).map_err(bind_error)?;
        let mut endpoint = quinn::Endpoint::new_with_abstract_socket(
            quinn::EndpointConfig::default(),
            Some(self.server_config()?),
            socket,
            // The impaired socket's timers are tokio's.
            Arc::new(quinn::TokioRuntime),
        )
        .map_err(bind_error)?;
        endpoint.set_default_client_config(self.client_config()?);
        Ok((endpoint, Some(handle)))
    }
}

/// The crypto provider: *ring*, which builds with nothing but a C compiler.
/// rustls deprecates it because it lacks post-quantum key exchange; the
/// alternative, aws-lc-rs, needs cmake on a fresh machine. Revisit when the
/// robot's link must resist a future quantum adversary.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// The transport settings of every connection (see the module docs).
pub fn transport() -> quinn::TransportConfig {
    let mut t = quinn::TransportConfig::default();
    t.keep_alive_interval(Some(KEEP_ALIVE));
    // IDLE_TIMEOUT is a few seconds, far inside the varint range.
    t.max_idle_timeout(Some(IDLE_TIMEOUT.try_into().expect("idle timeout fits a QUIC varint")));
    t.datagram_send_buffer_size(DATAGRAM_SEND_BUFFER);
    t.datagram_receive_buffer_size(Some(DATAGRAM_RECEIVE_BUFFER));
    // Small windows bound what a peer can make us buffer.
    t.stream_receive_window(STREAM_WINDOW.into());
    t.receive_window(CONNECTION_WINDOW.into());
    // And what a peer that advertises large windows can make us hold.
    t.send_window(CONNECTION_WINDOW.into());
    // One control stream (the operator opens it) and one view burst at a
    // time (the robot opens them; the next waits until this side has read
    // the last, which is what makes the robot skip frames instead of
    // queueing them); refuse more.
    t.max_concurrent_bidi_streams(1u8.into());
    t.max_concurrent_uni_streams(1u8.into());
    t
}

/// The common name of the certificate the peer presented, which the
/// handshake verified against the CA: who this really is, whatever name its
/// hello gives. `None` if there is none to read.
pub fn peer_name(connection: &quinn::Connection) -> Option<String> {
    let identity = connection.peer_identity()?;
    let chain = identity.downcast::<Vec<CertificateDer<'static>>>().ok()?;
    let (_, cert) = x509_parser::parse_x509_certificate(chain.first()?).ok()?;
    let cn = cert.subject().iter_common_name().next()?.as_str().ok()?;
    Some(crate::printable_name(cn))
}

/// A control- or view-stream message could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    /// The stream or connection ended.
    #[error("stream closed: {0}")]
    Closed(String),
    /// The message did not decode. After [`DecodeError::TooLarge`] the
    /// stream cannot be read on (its framing is lost); after the others it
    /// can.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The message could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// A view message decoded but is out of bounds; the stream reads on.
    #[error("view message refused: {0}")]
    Invalid(#[from] InvalidView),
}

/// Writes one framed control message.
pub async fn write_message<T: Serialize>(stream: &mut quinn::SendStream, message: &T) -> Result<(), StreamError> {
    let bytes = codec::frame(message, crate::MAX_CONTROL_BYTES)?;
    write_framed(stream, &bytes).await
}

/// Reads one framed control message; `Ok(None)` when the peer finished the
/// stream.
pub async fn read_message<T: DeserializeOwned>(stream: &mut quinn::RecvStream) -> Result<Option<T>, StreamError> {
    read_framed(stream, crate::MAX_CONTROL_BYTES).await
}

/// A view message framed for the view stream, at most
/// [`crate::MAX_VIEW_BYTES`] in its body: encode once, write to every
/// session with [`write_framed`].
pub fn frame_view(view: &View) -> Result<Vec<u8>, EncodeError> {
    codec::frame(view, crate::MAX_VIEW_BYTES)
}

/// Writes one view message.
pub async fn write_view(stream: &mut quinn::SendStream, view: &View) -> Result<(), StreamError> {
    write_framed(stream, &frame_view(view)?).await
}

/// Reads one view message, refusing any over [`crate::MAX_VIEW_BYTES`]
/// before reading its body, and any out of bounds ([`View::validate`]);
/// `Ok(None)` when the peer finished the stream.
pub async fn read_view(stream: &mut quinn::RecvStream) -> Result<Option<View>, StreamError> {
    let view: Option<View> = read_framed(stream, crate::MAX_VIEW_BYTES).await?;
    if let Some(v) = &view {
        v.validate()?;
    }
    Ok(view)
}

/// Writes bytes already framed ([`codec::frame`], [`frame_view`]).
pub async fn write_framed(stream: &mut quinn::SendStream, framed: &[u8]) -> Result<(), StreamError> {
    stream
        .write_all(framed)
        .await
        .map_err(|e| StreamError::Closed(e.to_string()))
}

async fn read_framed<T: DeserializeOwned>(
    stream: &mut quinn::RecvStream,
    max: usize,
) -> Result<Option<T>, StreamError> {
    let mut prefix = [0u8; 4];
    match stream.read_exact(&mut prefix).await {
        Ok(()) => {}
        Err(quinn::ReadExactError::FinishedEarly(0)) => return Ok(None),
        Err(e) => return Err(StreamError::Closed(e.to_string())),
    }
    let len = codec::frame_len(prefix, max)?;
    let mut body = vec![0u8; len];
    stream
        .read_exact(&mut body)
        .await
        .map_err(|e| StreamError::Closed(e.to_string()))?;
    Ok(Some(codec::decode(&body, max)?))
}
