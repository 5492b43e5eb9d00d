//! The byte stream under a qi session: plain TCP (`tcp://`, NAOqi's port 9559) or TLS over TCP
//! (`tcps://`, NAOqi 2.9's port 9503), where TLS starts with the first byte as in libqi.
//!
//! A session writes from the calling threads and reads from one reader thread. Plain TCP splits into two
//! handles of one socket. TLS keeps one rustls state machine for both directions, so it sits behind a
//! mutex: the reader blocks on the raw socket WITHOUT the lock, then takes it only to feed the bytes in
//! and drain plaintext; a writer takes it to encrypt and send. Neither blocks the other for long.
//!
//! Trust: a robot's certificate is self-signed, so there is no CA to check it against. The operator
//! either gives the robot's certificate (`--nao-cert FILE`: the robot must present exactly that one) or
//! says explicitly that any certificate will do (`--nao-insecure`: the link is encrypted but anyone on
//! the network could pretend to be the robot). Without either, a `tcps://` connection is refused before
//! anything is sent.

use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::crypto::{verify_tls12_signature, verify_tls13_signature, WebPkiSupportedAlgorithms};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{ClientConfig, ClientConnection, DigitallySignedStruct, SignatureScheme};
use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// How a `tcps://` robot's certificate is trusted.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum TlsTrust {
    /// Nothing given: a `tcps://` connection is refused with an error saying what to pass.
    #[default]
    Unset,
    /// Accept only a certificate equal to one in this PEM file (the robot's own, self-signed).
    Pinned(PathBuf),
    /// Accept any certificate. Encrypted, but not authenticated: only on an explicit operator option.
    AnyCertificate,
}

/// Why TLS could not be set up or the handshake failed.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error(
        "TLS needs to know which certificate to trust: pass --nao-cert FILE with the robot's certificate \
         (PEM; e.g. `openssl s_client -connect HOST:9503 </dev/null | openssl x509 > nao.pem`), or \
         --nao-insecure to accept any certificate (encrypted but not authenticated)"
    )]
    TrustUnset,
    #[error("cannot read the robot certificate file {path}: {reason}")]
    CertFile { path: String, reason: String },
    #[error("the robot presented a certificate other than the one in {path}: refusing to talk to it")]
    NotPinned { path: String },
    #[error("TLS handshake failed: {0}")]
    Handshake(String),
    #[error("{host:?} is not a valid TLS server name: {reason}")]
    ServerName { host: String, reason: String },
    #[error("TLS configuration: {0}")]
    Config(String),
}

#[derive(Debug)]
enum Accept {
    Pinned {
        certs: Vec<CertificateDer<'static>>,
        path: String,
    },
    Any,
}

/// Checks the robot's certificate per [`TlsTrust`]; the handshake signatures are always verified, so
/// the peer must hold the private key of the certificate it shows.
#[derive(Debug)]
struct RobotCertVerifier {
    accept: Accept,
    algorithms: WebPkiSupportedAlgorithms,
    /// Set when the pinned certificate did not match, to report that instead of a generic alert.
    mismatch: AtomicBool,
}

impl ServerCertVerifier for RobotCertVerifier {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        match &self.accept {
            Accept::Any => Ok(ServerCertVerified::assertion()),
            // Byte equality with a certificate the operator handed us: the name and validity dates of a
            // robot's self-signed certificate say nothing more than that.
            Accept::Pinned { certs, .. } if certs.iter().any(|c| c.as_ref() == end_entity.as_ref()) => {
                Ok(ServerCertVerified::assertion())
            }
            Accept::Pinned { .. } => {
                self.mismatch.store(true, Ordering::SeqCst);
                Err(rustls::Error::InvalidCertificate(
                    rustls::CertificateError::ApplicationVerificationFailure,
                ))
            }
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        verify_tls12_signature(message, cert, dss, &self.algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        verify_tls13_signature(message, cert, dss, &self.algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.algorithms.supported_schemes()
    }
}

fn load_certs(path: &PathBuf) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let bad = |reason: String| TlsError::CertFile {
        path: path.display().to_string(),
        reason,
    };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(path)
        .map_err(|e| bad(e.to_string()))?
        .collect::<Result<_, _>>()
        .map_err(|e| bad(e.to_string()))?;
    if certs.is_empty() {
        return Err(bad(
            "no PEM certificate (-----BEGIN CERTIFICATE-----) in it".into()
        ));
    }
    Ok(certs)
}

/// The TLS session state shared by the reader and the writers, with the socket it writes to.
pub(crate) struct TlsState {
    conn: ClientConnection,
    sock: TcpStream,
}

impl TlsState {
    fn flush(&mut self) -> io::Result<()> {
        while self.conn.wants_write() {
            self.conn.write_tls(&mut self.sock)?;
        }
        Ok(())
    }
}

fn lock(m: &Mutex<TlsState>) -> MutexGuard<'_, TlsState> {
    // A panic while holding this lock leaves a TLS state that the next use reports as broken, if it is.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Wrap a connected socket in TLS and complete the handshake (bounded by `timeout`).
fn handshake(
    sock: &TcpStream,
    host: &str,
    trust: &TlsTrust,
    timeout: Duration,
) -> Result<Arc<Mutex<TlsState>>, TlsError> {
    let accept = match trust {
        TlsTrust::Unset => return Err(TlsError::TrustUnset),
        TlsTrust::AnyCertificate => Accept::Any,
        TlsTrust::Pinned(path) => Accept::Pinned {
            certs: load_certs(path)?,
            path: path.display().to_string(),
        },
    };
    // ring's provider: deprecated only for lacking post-quantum key exchange, which NAOqi does not offer
    // either; aws-lc-rs (which has it) needs cmake and minutes of build on this kind of machine.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let verifier = Arc::new(RobotCertVerifier {
        accept,
        algorithms: provider.signature_verification_algorithms,
        mismatch: AtomicBool::new(false),
    });
    let config = ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| TlsError::Config(e.to_string()))?
        .dangerous()
        .with_custom_certificate_verifier(verifier.clone())
        .with_no_client_auth();
    let name = ServerName::try_from(host.to_string()).map_err(|e| TlsError::ServerName {
        host: host.to_string(),
        reason: e.to_string(),
    })?;
    let conn =
        ClientConnection::new(Arc::new(config), name).map_err(|e| TlsError::Handshake(e.to_string()))?;
    let io_err = |e: io::Error| TlsError::Handshake(e.to_string());
    let sock = sock.try_clone().map_err(io_err)?;
    sock.set_read_timeout(Some(timeout)).map_err(io_err)?;
    let mut state = TlsState { conn, sock };
    while state.conn.is_handshaking() {
        if let Err(e) = state.conn.complete_io(&mut state.sock) {
            if verifier.mismatch.load(Ordering::SeqCst) {
                if let Accept::Pinned { path, .. } = &verifier.accept {
                    return Err(TlsError::NotPinned { path: path.clone() });
                }
            }
            return Err(match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => TlsError::Handshake(format!(
                    "no answer within {} ms (is it a TLS port?)",
                    timeout.as_millis()
                )),
                io::ErrorKind::UnexpectedEof => {
                    TlsError::Handshake("the robot closed the connection (is it a TLS port?)".into())
                }
                _ => TlsError::Handshake(e.to_string()),
            });
        }
    }
    state.sock.set_read_timeout(None).map_err(io_err)?;
    Ok(Arc::new(Mutex::new(state)))
}

/// The sending side of a session's stream.
pub(crate) enum Writer {
    Plain(TcpStream),
    Tls(Arc<Mutex<TlsState>>),
}

impl Writer {
    pub(crate) fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        match self {
            Writer::Plain(s) => s.write_all(bytes),
            Writer::Tls(state) => {
                let mut st = lock(state);
                st.conn.writer().write_all(bytes)?;
                st.flush()
            }
        }
    }
}

/// The receiving side, owned by the reader thread.
pub(crate) enum Reader {
    Plain(TcpStream),
    Tls {
        sock: TcpStream,
        state: Arc<Mutex<TlsState>>,
        /// Ciphertext read from the socket and not yet taken by rustls: `buf[start..end]`.
        buf: Box<[u8]>,
        start: usize,
        end: usize,
    },
}

impl Read for Reader {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        match self {
            Reader::Plain(s) => s.read(out),
            Reader::Tls {
                sock,
                state,
                buf,
                start,
                end,
            } => loop {
                {
                    let mut st = lock(state);
                    match st.conn.reader().read(out) {
                        // Ok(0): the robot closed the TLS session cleanly (close_notify).
                        Ok(n) => return Ok(n),
                        Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                        Err(e) => return Err(e),
                    }
                    if *start < *end {
                        let mut pending = &buf[*start..*end];
                        let used = st.conn.read_tls(&mut pending)?;
                        *start += used;
                        st.conn
                            .process_new_packets()
                            .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
                        // Alerts or key updates rustls wants to answer.
                        st.flush()?;
                        continue;
                    }
                }
                // Block on the socket without the lock, so writers are never held up by a quiet robot.
                let n = sock.read(buf)?;
                if n == 0 {
                    return Ok(0);
                }
                *start = 0;
                *end = n;
            },
        }
    }
}

/// A connected stream, split for the session.
pub(crate) struct Split {
    pub writer: Writer,
    pub reader: Reader,
    /// To shut the socket down from the session's drop (wakes the reader).
    pub control: TcpStream,
}

/// Split a connected socket, doing the TLS handshake first when `tls` is set.
pub(crate) fn split(
    sock: TcpStream,
    tls: Option<(&str, &TlsTrust)>,
    timeout: Duration,
) -> Result<Split, SplitError> {
    let control = sock.try_clone().map_err(SplitError::Io)?;
    match tls {
        None => {
            let reader = Reader::Plain(sock.try_clone().map_err(SplitError::Io)?);
            Ok(Split {
                writer: Writer::Plain(sock),
                reader,
                control,
            })
        }
        Some((host, trust)) => {
            let state = handshake(&sock, host, trust, timeout).map_err(SplitError::Tls)?;
            Ok(Split {
                writer: Writer::Tls(state.clone()),
                reader: Reader::Tls {
                    sock,
                    state,
                    buf: vec![0u8; 16 * 1024].into_boxed_slice(),
                    start: 0,
                    end: 0,
                },
                control,
            })
        }
    }
}

pub(crate) enum SplitError {
    Io(io::Error),
    Tls(TlsError),
}

/// Shut both directions (the reader thread then sees end of stream).
pub(crate) fn shutdown(control: &TcpStream) {
    let _ = control.shutdown(Shutdown::Both);
}
