//! A qi messaging client session over TCP or TLS: connect, authenticate (capability exchange), look
//! services up in the ServiceDirectory, read metaObjects, and call methods with timeouts and cancellation.
//!
//! One reader thread per connection takes every incoming message and hands replies to the caller waiting
//! for that id, so several calls may be in flight at once (the arm sends getAngles and getStiffnesses
//! together) and a lost connection is seen at once, not at the next call.

use crate::message::{Address, FrameError, Message, MessageType, FLAG_DYNAMIC_PAYLOAD};
use crate::signature::Sig;
use crate::transport::{self, Reader, SplitError, TlsError, TlsTrust, Writer};
use crate::value::{decode_all, encode, DecodeError, Value};
use std::collections::HashMap;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{mpsc, Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

/// NAOqi's port.
pub const DEFAULT_PORT: u16 = 9559;
/// NAOqi 2.9's TLS gateway port (`tcps://`).
pub const DEFAULT_TLS_PORT: u16 = 9503;
/// The server's control channel (service 0, object 0) and its `authenticate` action.
const AUTHENTICATE: Address = Address {
    service: 0,
    object: 0,
    action: 8,
};
const SERVICE_DIRECTORY: u32 = 1;
/// A service's main object.
const MAIN_OBJECT: u32 = 1;
const ACTION_METAOBJECT: u32 = 2;
/// `ServiceDirectory.service(name)`.
const ACTION_SERVICE: u32 = 100;

/// The metaObject's own type, as the peer declares it for method 2.
pub const METAOBJECT_SIGNATURE: &str = "({I(Issss[(ss)<MetaMethodParameter,name,description>]s)\
<MetaMethod,uid,returnSignature,name,parametersSignature,description,parameters,returnDescription>}\
{I(Iss)<MetaSignal,uid,name,signature>}{I(Iss)<MetaProperty,uid,name,signature>}s)\
<MetaObject,methods,signals,properties,description>";
/// `ServiceDirectory.service`'s return type.
pub const SERVICE_INFO_SIGNATURE: &str =
    "(sIsI[s]ss)<ServiceInfo,name,serviceId,machineId,processId,endpoints,sessionId,objectUid>";

/// `__qi_auth_state` values.
const AUTH_ERROR: u32 = 1;
const AUTH_CONTINUE: u32 = 2;
const AUTH_DONE: u32 = 3;

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("bad robot URL {url:?}: {reason}")]
    BadUrl { url: String, reason: String },
    #[error("{endpoint}: {source}")]
    Tls {
        endpoint: String,
        #[source]
        source: TlsError,
    },
    #[error("cannot resolve host {host:?}: {reason}")]
    Resolve { host: String, reason: String },
    #[error("connection refused by {addr}: is NAOqi running there, on that port?")]
    Refused { addr: String },
    #[error("cannot connect to {addr}: {reason}")]
    Connect { addr: String, reason: String },
    #[error("{endpoint}: authentication failed: {reason}")]
    Auth { endpoint: String, reason: String },
    #[error("{endpoint}: no service {name:?} is registered ({reason})")]
    ServiceNotFound {
        endpoint: String,
        name: String,
        reason: String,
    },
    #[error("{service} has no method {method:?} (it offers: {offered})")]
    MethodNotFound {
        service: String,
        method: String,
        offered: String,
    },
    #[error(
        "{service}.{method} has the signature {found}, expected {expected}: this is not the ALMotion this \
         driver was written for"
    )]
    SignatureMismatch {
        service: String,
        method: String,
        expected: String,
        found: String,
    },
    #[error("{what}: the peer answered with an error: {message}")]
    Remote { what: String, message: String },
    #[error("{what}: no reply within {after_ms} ms (call cancelled)")]
    Timeout { what: String, after_ms: u64 },
    #[error("{what}: the call was cancelled by the peer")]
    Canceled { what: String },
    #[error("{what}: connection lost: {reason}")]
    Disconnected { what: String, reason: String },
    #[error("{what}: bad reply: {reason}")]
    BadReply { what: String, reason: String },
    #[error("{what}: cannot encode the arguments: {reason}")]
    Encode { what: String, reason: String },
}

impl ClientError {
    /// True when the connection is gone (as opposed to one call failing).
    pub fn is_disconnect(&self) -> bool {
        matches!(self, ClientError::Disconnected { .. })
    }
}

/// Where to connect.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub host: String,
    pub port: u16,
    /// TLS from the first byte (`tcps://`), as NAOqi 2.9 serves on port 9503.
    pub tls: bool,
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let scheme = if self.tls { "tcps" } else { "tcp" };
        if self.host.contains(':') {
            write!(f, "{scheme}://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}://{}:{}", self.host, self.port)
        }
    }
}

/// The URL schemes `--robot` takes for a NAO.
pub const URL_SCHEMES: [&str; 4] = ["nao://", "tcp://", "nao+tls://", "tcps://"];

/// `nao://HOST[:PORT]` or `tcp://HOST[:PORT]` (plain, port 9559 by default), `nao+tls://HOST[:PORT]` or
/// `tcps://HOST[:PORT]` (TLS, port 9503 by default).
pub fn parse_url(url: &str) -> Result<Endpoint, ClientError> {
    let bad = |reason: &str| ClientError::BadUrl {
        url: url.to_string(),
        reason: reason.to_string(),
    };
    let (rest, tls) = if let Some(r) = url.strip_prefix("nao://") {
        (r, false)
    } else if let Some(r) = url.strip_prefix("tcp://") {
        (r, false)
    } else if let Some(r) = url.strip_prefix("nao+tls://") {
        (r, true)
    } else if let Some(r) = url.strip_prefix("tcps://") {
        (r, true)
    } else {
        return Err(bad(
            "expected nao://HOST[:PORT], tcp://HOST[:PORT], nao+tls://HOST[:PORT] or tcps://HOST[:PORT]",
        ));
    };
    let rest = rest.trim_end_matches('/');
    if rest.is_empty() {
        return Err(bad("no host"));
    }
    // [::1]:9559, host:9559, host
    let (host, port) = if let Some(v6) = rest.strip_prefix('[') {
        let (h, after) = v6
            .split_once(']')
            .ok_or_else(|| bad("unclosed '[' in an IPv6 address"))?;
        match after.strip_prefix(':') {
            Some(p) => (h.to_string(), Some(p)),
            None if after.is_empty() => (h.to_string(), None),
            None => return Err(bad("unexpected text after the IPv6 address")),
        }
    } else {
        match rest.rsplit_once(':') {
            Some((h, p)) => (h.to_string(), Some(p)),
            None => (rest.to_string(), None),
        }
    };
    if host.is_empty() || host.contains('/') {
        return Err(bad("no host"));
    }
    let port = match port {
        Some(p) => p
            .parse::<u16>()
            .ok()
            .filter(|p| *p != 0)
            .ok_or_else(|| bad(&format!("port {p:?} is not a number 1..65535")))?,
        None if tls => DEFAULT_TLS_PORT,
        None => DEFAULT_PORT,
    };
    Ok(Endpoint { host, port, tls })
}

/// User and token, for robots that ask for them (NAOqi 2.5+ with login enabled).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Credentials {
    pub user: String,
    pub token: String,
}

#[derive(Debug, Clone)]
pub struct ConnectOptions {
    pub connect_timeout: Duration,
    /// Timeout of the handshake calls (authenticate, service lookup, metaObject).
    pub call_timeout: Duration,
    pub credentials: Option<Credentials>,
    /// Which certificate a `tcps://` robot may present.
    pub tls_trust: TlsTrust,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        ConnectOptions {
            connect_timeout: Duration::from_secs(3),
            call_timeout: Duration::from_secs(3),
            credentials: None,
            tls_trust: TlsTrust::Unset,
        }
    }
}

/// What the ServiceDirectory says of a service.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceInfo {
    pub name: String,
    pub id: u32,
    pub endpoints: Vec<String>,
}

/// One method of a metaObject.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetaMethod {
    pub id: u32,
    pub name: String,
    pub parameters: String,
    pub returns: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetaObject {
    pub methods: Vec<MetaMethod>,
}

impl MetaObject {
    /// Read the methods out of a decoded metaObject value.
    pub fn from_value(v: &Value) -> Result<MetaObject, String> {
        let fields = v.as_list().ok_or("not a tuple")?;
        let methods = fields.first().and_then(Value::as_map).ok_or("no method map")?;
        let mut out = Vec::with_capacity(methods.len());
        for (key, m) in methods {
            let f = m.as_list().ok_or("a method is not a tuple")?;
            let text = |i: usize| f.get(i).and_then(Value::as_str).map(str::to_string);
            let id = key.as_u32().ok_or("a method id is not a number")?;
            match (text(1), text(2), text(3)) {
                (Some(returns), Some(name), Some(parameters)) => out.push(MetaMethod {
                    id,
                    name,
                    parameters,
                    returns,
                }),
                _ => return Err(format!("method {id} lacks its name or signatures")),
            }
        }
        Ok(MetaObject { methods: out })
    }

    /// The action id of `name` with exactly these parameter and return signatures.
    pub fn method(
        &self,
        service: &str,
        name: &str,
        parameters: &str,
        returns: &str,
    ) -> Result<u32, ClientError> {
        let same_name: Vec<&MetaMethod> = self.methods.iter().filter(|m| m.name == name).collect();
        if same_name.is_empty() {
            let mut offered: Vec<&str> = self.methods.iter().map(|m| m.name.as_str()).collect();
            offered.sort_unstable();
            offered.dedup();
            return Err(ClientError::MethodNotFound {
                service: service.to_string(),
                method: name.to_string(),
                offered: offered.join(", "),
            });
        }
        if let Some(m) = same_name
            .iter()
            .find(|m| m.parameters == parameters && m.returns == returns)
        {
            return Ok(m.id);
        }
        Err(ClientError::SignatureMismatch {
            service: service.to_string(),
            method: name.to_string(),
            expected: format!("{name}::{parameters} -> {returns}"),
            found: same_name
                .iter()
                .map(|m| format!("{}::{} -> {}", m.name, m.parameters, m.returns))
                .collect::<Vec<_>>()
                .join(" | "),
        })
    }
}

type ReplySender = mpsc::Sender<Message>;

struct Inner {
    endpoint: String,
    writer: Mutex<Writer>,
    /// A handle on the socket to shut it down (wakes the reader thread).
    control: TcpStream,
    pending: Mutex<HashMap<u32, ReplySender>>,
    next_id: AtomicU32,
    alive: AtomicBool,
    loss: Mutex<Option<String>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding these locks leaves plain data (a map, a socket) usable: take it anyway.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Inner {
    fn loss_reason(&self) -> String {
        lock(&self.loss).clone().unwrap_or_else(|| "closed".to_string())
    }

    fn lose(&self, reason: String) {
        {
            let mut l = lock(&self.loss);
            if l.is_none() {
                *l = Some(reason);
            }
        }
        self.alive.store(false, Ordering::SeqCst);
        // Dropping the senders wakes every waiting caller with a disconnect.
        lock(&self.pending).clear();
    }

    fn send(&self, msg: &Message, what: &str) -> Result<(), ClientError> {
        let bytes = msg.to_bytes().ok_or_else(|| ClientError::Encode {
            what: what.to_string(),
            reason: "payload larger than 4 GiB".into(),
        })?;
        let r = lock(&self.writer).write_all(&bytes);
        r.map_err(|e| {
            let reason = format!("write failed: {e}");
            self.lose(reason.clone());
            ClientError::Disconnected {
                what: what.to_string(),
                reason,
            }
        })
    }
}

/// A call sent and not yet answered.
pub struct PendingCall {
    inner: Arc<Inner>,
    id: u32,
    address: Address,
    rx: mpsc::Receiver<Message>,
    what: String,
}

impl PendingCall {
    /// Wait for the reply. On timeout, the call is cancelled at the peer (type 7) and its late reply, if
    /// one comes, is dropped by the reader.
    pub fn wait(self, timeout: Duration) -> Result<Message, ClientError> {
        match self.rx.recv_timeout(timeout) {
            Ok(m) => Ok(m),
            Err(mpsc::RecvTimeoutError::Timeout) => Err(self.give_up(timeout)),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(ClientError::Disconnected {
                what: self.what,
                reason: self.inner.loss_reason(),
            }),
        }
    }

    /// Wait at most `budget` for the reply without giving the call up: `Ok(None)` while it is still
    /// outstanding, so a control loop can go on and look again next period (pipelined calls).
    pub fn poll(&self, budget: Duration) -> Result<Option<Message>, ClientError> {
        let r = if budget.is_zero() {
            self.rx.try_recv().map_err(|e| match e {
                mpsc::TryRecvError::Empty => mpsc::RecvTimeoutError::Timeout,
                mpsc::TryRecvError::Disconnected => mpsc::RecvTimeoutError::Disconnected,
            })
        } else {
            self.rx.recv_timeout(budget)
        };
        match r {
            Ok(m) => Ok(Some(m)),
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(ClientError::Disconnected {
                what: self.what.clone(),
                reason: self.inner.loss_reason(),
            }),
        }
    }

    /// Stop waiting: cancel the call at the peer (type 7); its late reply, if one comes, is dropped by
    /// the reader. Returns the timeout error the caller reports, `waited` being how long it waited.
    pub fn give_up(self, waited: Duration) -> ClientError {
        lock(&self.inner.pending).remove(&self.id);
        let cancel_id = self.inner.next_id.fetch_add(1, Ordering::Relaxed);
        let cancel = Message::new(
            cancel_id,
            MessageType::Cancel,
            Address {
                action: 0,
                ..self.address
            },
            self.id.to_le_bytes().to_vec(),
        );
        // A failed cancel means the link is gone; the timeout is still what the caller sees.
        let _ = self.inner.send(&cancel, &self.what);
        ClientError::Timeout {
            what: self.what,
            after_ms: waited.as_millis() as u64,
        }
    }

    /// What this call is, for messages.
    pub fn what(&self) -> &str {
        &self.what
    }

    /// Wait, then decode the reply as `returns` (or report the peer's error).
    pub fn value(self, returns: &Sig, timeout: Duration) -> Result<Value, ClientError> {
        let what = self.what.clone();
        let m = self.wait(timeout)?;
        reply_value(&m, returns, &what)
    }
}

/// The value of a reply, or the error it carries.
pub fn reply_value(m: &Message, returns: &Sig, what: &str) -> Result<Value, ClientError> {
    let bad = |e: DecodeError| ClientError::BadReply {
        what: what.to_string(),
        reason: e.to_string(),
    };
    match m.kind {
        MessageType::Reply => {
            if m.flags & FLAG_DYNAMIC_PAYLOAD != 0 {
                let v = decode_all(&Sig::Dynamic, &m.payload, what).map_err(bad)?;
                Ok(v.undynamic().clone())
            } else {
                decode_all(returns, &m.payload, what).map_err(bad)
            }
        }
        MessageType::Error => Err(ClientError::Remote {
            what: what.to_string(),
            message: error_text(&m.payload),
        }),
        MessageType::Canceled => Err(ClientError::Canceled {
            what: what.to_string(),
        }),
        other => Err(ClientError::BadReply {
            what: what.to_string(),
            reason: format!("unexpected message type {other:?}"),
        }),
    }
}

/// An error message's payload is a dynamic value, a string in practice.
pub fn error_text(payload: &[u8]) -> String {
    match decode_all(&Sig::Dynamic, payload, "error") {
        Ok(v) => match v.as_str() {
            Some(s) => s.to_string(),
            None => format!("{:?}", v.undynamic()),
        },
        Err(e) => format!("(undecodable error payload: {e})"),
    }
}

/// A connection to a qi endpoint (a robot's NAOqi, or any libqi ServiceDirectory).
pub struct Session {
    inner: Arc<Inner>,
    reader: Option<JoinHandle<()>>,
    call_timeout: Duration,
    issued_token: Option<String>,
}

impl Session {
    /// Connect and authenticate.
    pub fn connect(endpoint: &Endpoint, options: &ConnectOptions) -> Result<Session, ClientError> {
        // Refuse a TLS robot without a trust decision before sending anything.
        if endpoint.tls && options.tls_trust == TlsTrust::Unset {
            return Err(ClientError::Tls {
                endpoint: endpoint.to_string(),
                source: TlsError::TrustUnset,
            });
        }
        let addrs: Vec<SocketAddr> = (endpoint.host.as_str(), endpoint.port)
            .to_socket_addrs()
            .map_err(|e| ClientError::Resolve {
                host: endpoint.host.clone(),
                reason: e.to_string(),
            })?
            .collect();
        let mut last = None;
        let mut stream = None;
        for a in &addrs {
            match TcpStream::connect_timeout(a, options.connect_timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = Some((a, e)),
            }
        }
        let stream = match (stream, last) {
            (Some(s), _) => s,
            (None, Some((a, e))) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                return Err(ClientError::Refused { addr: a.to_string() })
            }
            (None, Some((a, e))) => {
                return Err(ClientError::Connect {
                    addr: a.to_string(),
                    reason: if e.kind() == std::io::ErrorKind::TimedOut {
                        format!("no answer within {} ms", options.connect_timeout.as_millis())
                    } else {
                        e.to_string()
                    },
                })
            }
            (None, None) => {
                return Err(ClientError::Resolve {
                    host: endpoint.host.clone(),
                    reason: "no address".into(),
                })
            }
        };
        let io_err = |e: std::io::Error| ClientError::Connect {
            addr: endpoint.to_string(),
            reason: e.to_string(),
        };
        // Small request/reply messages: Nagle's delay would dominate the round trip.
        stream.set_nodelay(true).map_err(io_err)?;
        let tls = endpoint
            .tls
            .then_some((endpoint.host.as_str(), &options.tls_trust));
        let split = match transport::split(stream, tls, options.connect_timeout) {
            Ok(s) => s,
            Err(SplitError::Io(e)) => return Err(io_err(e)),
            Err(SplitError::Tls(source)) => {
                return Err(ClientError::Tls {
                    endpoint: endpoint.to_string(),
                    source,
                })
            }
        };
        let read_half = split.reader;
        let inner = Arc::new(Inner {
            endpoint: endpoint.to_string(),
            writer: Mutex::new(split.writer),
            control: split.control,
            pending: Mutex::new(HashMap::new()),
            next_id: AtomicU32::new(1),
            alive: AtomicBool::new(true),
            loss: Mutex::new(None),
        });
        let reader_inner = inner.clone();
        let reader = std::thread::Builder::new()
            .name("qi-reader".into())
            .spawn(move || read_loop(read_half, reader_inner))
            .map_err(io_err)?;
        let mut session = Session {
            inner,
            reader: Some(reader),
            call_timeout: options.call_timeout,
            issued_token: None,
        };
        session.authenticate(options.credentials.as_ref())?;
        Ok(session)
    }

    pub fn endpoint(&self) -> &str {
        &self.inner.endpoint
    }

    /// False once the connection has dropped (seen by the reader thread).
    pub fn is_alive(&self) -> bool {
        self.inner.alive.load(Ordering::SeqCst)
    }

    /// Why the connection dropped, if it has.
    pub fn loss_reason(&self) -> Option<String> {
        lock(&self.inner.loss).clone()
    }

    /// Send a call with already-encoded arguments.
    pub fn start_raw(
        &self,
        address: Address,
        payload: Vec<u8>,
        what: &str,
    ) -> Result<PendingCall, ClientError> {
        if !self.is_alive() {
            return Err(ClientError::Disconnected {
                what: what.to_string(),
                reason: self.inner.loss_reason(),
            });
        }
        let id = self.inner.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = mpsc::channel();
        lock(&self.inner.pending).insert(id, tx);
        let msg = Message::new(id, MessageType::Call, address, payload);
        if let Err(e) = self.inner.send(&msg, what) {
            lock(&self.inner.pending).remove(&id);
            return Err(e);
        }
        Ok(PendingCall {
            inner: self.inner.clone(),
            id,
            address,
            rx,
            what: what.to_string(),
        })
    }

    /// Encode `args` (a tuple) as `params` and send the call.
    pub fn start(
        &self,
        address: Address,
        params: &Sig,
        args: &Value,
        what: &str,
    ) -> Result<PendingCall, ClientError> {
        let mut payload = Vec::new();
        encode(params, args, &mut payload).map_err(|e| ClientError::Encode {
            what: what.to_string(),
            reason: e.to_string(),
        })?;
        self.start_raw(address, payload, what)
    }

    /// Call and wait for the decoded reply.
    pub fn call(
        &self,
        address: Address,
        params: &Sig,
        args: &Value,
        returns: &Sig,
        timeout: Duration,
        what: &str,
    ) -> Result<Value, ClientError> {
        self.start(address, params, args, what)?.value(returns, timeout)
    }

    /// The capability exchange, with login when the robot asks for it. libqi's server answers with
    /// `__qi_auth_state`: 3 done, 1 refused (`__qi_auth_err_reason`), 2 continue, which NAOqi uses to
    /// rotate a token (`auth_newToken`): the client then logs in again with the new token, and must use
    /// it from then on ([`Session::issued_token`]).
    fn authenticate(&mut self, credentials: Option<&Credentials>) -> Result<(), ClientError> {
        let what = format!("{}: authenticate", self.inner.endpoint);
        let params = Sig::Map(Box::new(Sig::String), Box::new(Sig::Dynamic));
        let flag = |k: &str, b: bool| {
            (
                Value::String(k.to_string()),
                Value::Dynamic(Sig::Bool, Box::new(Value::Bool(b))),
            )
        };
        let login = |user: &str, token: &str| {
            vec![
                (Value::String("auth_user".into()), Value::dyn_string(user)),
                (Value::String("auth_token".into()), Value::dyn_string(token)),
            ]
        };
        // Only what this client handles: replies without flags, cancellable calls. No objects
        // travel, so ObjectPtrUID / MetaObjectCache are off.
        let mut request = vec![
            flag("ClientServerSocket", true),
            flag("MessageFlags", false),
            flag("MetaObjectCache", false),
            flag("ObjectPtrUID", false),
            flag("RelativeEndpointURI", true),
            flag("RemoteCancelableCalls", true),
        ];
        if let Some(c) = credentials {
            request.extend(login(&c.user, &c.token));
        }
        let auth_error = |reason: String| ClientError::Auth {
            endpoint: self.inner.endpoint.clone(),
            reason,
        };
        // Capabilities (+ credentials), then at most one login with a rotated token.
        for round in 0..2 {
            let reply = self.call(
                AUTHENTICATE,
                &params,
                &Value::Map(request.clone()),
                &params,
                self.call_timeout,
                &what,
            )?;
            let state = match reply.get("__qi_auth_state") {
                // Servers that predate authentication reply with their capabilities only.
                None => return Ok(()),
                Some(s) => s.as_u32().ok_or_else(|| ClientError::BadReply {
                    what: what.clone(),
                    reason: format!("__qi_auth_state is {s:?}, not a number"),
                })?,
            };
            match state {
                AUTH_DONE => return Ok(()),
                AUTH_ERROR => {
                    let reason = reply
                        .get("__qi_auth_err_reason")
                        .and_then(Value::as_str)
                        .unwrap_or("the robot gave no reason");
                    return Err(auth_error(format!("the robot refused the login: {reason}")));
                }
                AUTH_CONTINUE => {
                    let Some(c) = credentials else {
                        return Err(auth_error(
                            "the robot asks for a user and token; give them with SOFTGRASP_NAO_USER / \
                             SOFTGRASP_NAO_TOKEN"
                                .into(),
                        ));
                    };
                    let new_token = reply.get("auth_newToken").and_then(Value::as_str);
                    match new_token {
                        Some(t) if round == 0 => {
                            tracing::warn!(
                                user = %c.user,
                                "the robot issued a new token for this user; it replaces SOFTGRASP_NAO_TOKEN"
                            );
                            request = login(&c.user, t);
                            self.issued_token = Some(t.to_string());
                        }
                        Some(_) => {
                            return Err(auth_error(
                                "the robot rotated the token a second time in one login".into(),
                            ))
                        }
                        None => {
                            return Err(auth_error(
                                "the robot asks to continue the login but sent no new token \
                                 (auth_newToken)"
                                    .into(),
                            ))
                        }
                    }
                }
                other => {
                    return Err(ClientError::BadReply {
                        what,
                        reason: format!("unknown __qi_auth_state {other}"),
                    })
                }
            }
        }
        Err(auth_error(
            "the robot still asks to continue after logging in with its new token".into(),
        ))
    }

    /// A token the robot issued during login (it replaces the one given): use it for the next login.
    pub fn issued_token(&self) -> Option<&str> {
        self.issued_token.as_deref()
    }

    /// Look a service up in the ServiceDirectory.
    pub fn service(&self, name: &str) -> Result<ServiceInfo, ClientError> {
        let what = format!("ServiceDirectory.service({name:?})");
        let address = Address {
            service: SERVICE_DIRECTORY,
            object: MAIN_OBJECT,
            action: ACTION_SERVICE,
        };
        let params = Sig::Tuple(vec![Sig::String], None);
        let returns = service_info_sig();
        let args = Value::Tuple(vec![Value::String(name.to_string())]);
        let v = match self.call(address, &params, &args, &returns, self.call_timeout, &what) {
            Ok(v) => v,
            Err(ClientError::Remote { message, .. }) => {
                return Err(ClientError::ServiceNotFound {
                    endpoint: self.inner.endpoint.clone(),
                    name: name.to_string(),
                    reason: message,
                })
            }
            Err(e) => return Err(e),
        };
        let f = v.as_list().unwrap_or(&[]);
        let bad = |reason: &str| ClientError::BadReply {
            what: what.clone(),
            reason: reason.to_string(),
        };
        let id = f
            .get(1)
            .and_then(Value::as_u32)
            .ok_or_else(|| bad("no service id"))?;
        let endpoints = f
            .get(4)
            .and_then(Value::as_list)
            .map(|l| l.iter().filter_map(|e| e.as_str().map(str::to_string)).collect())
            .unwrap_or_default();
        Ok(ServiceInfo {
            name: f.first().and_then(Value::as_str).unwrap_or(name).to_string(),
            id,
            endpoints,
        })
    }

    /// The metaObject of a service's main object.
    pub fn meta_object(&self, service: u32, service_name: &str) -> Result<MetaObject, ClientError> {
        let what = format!("{service_name}.metaObject");
        let address = Address {
            service,
            object: MAIN_OBJECT,
            action: ACTION_METAOBJECT,
        };
        let params = Sig::Tuple(vec![Sig::UInt32], None);
        let returns = metaobject_sig();
        let v = self.call(
            address,
            &params,
            &Value::Tuple(vec![Value::UInt32(MAIN_OBJECT)]),
            &returns,
            self.call_timeout,
            &what,
        )?;
        MetaObject::from_value(&v).map_err(|reason| ClientError::BadReply { what, reason })
    }
}

/// The metaObject signature, parsed. The constant is a valid signature (a unit test parses it).
pub fn metaobject_sig() -> Sig {
    Sig::parse(METAOBJECT_SIGNATURE).unwrap_or(Sig::Dynamic)
}

/// The ServiceInfo signature, parsed. The constant is a valid signature (a unit test parses it).
pub fn service_info_sig() -> Sig {
    Sig::parse(SERVICE_INFO_SIGNATURE).unwrap_or(Sig::Dynamic)
}

impl Drop for Session {
    fn drop(&mut self) {
        self.inner.lose("session closed".into());
        transport::shutdown(&self.inner.control);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}

fn read_loop(mut stream: Reader, inner: Arc<Inner>) {
    loop {
        match Message::read_from(&mut stream) {
            Ok(m) => match m.kind {
                MessageType::Reply | MessageType::Error | MessageType::Canceled => {
                    let tx = lock(&inner.pending).remove(&m.id);
                    match tx {
                        // The caller may have given up (timeout) between remove and send: fine.
                        Some(tx) => {
                            let _ = tx.send(m);
                        }
                        None => tracing::debug!(id = m.id, "reply to a call nobody waits for (timed out)"),
                    }
                }
                kind => tracing::debug!(?kind, id = m.id, "ignored message from the peer"),
            },
            Err(e) => {
                let reason = match e {
                    FrameError::Io(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                        "the peer closed the connection".to_string()
                    }
                    FrameError::Io(e) => e.to_string(),
                    other => format!("protocol error, connection dropped: {other}"),
                };
                inner.lose(reason);
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls() {
        assert_eq!(
            parse_url("nao://192.168.1.10").unwrap(),
            Endpoint {
                host: "192.168.1.10".into(),
                port: 9559,
                tls: false,
            }
        );
        assert_eq!(parse_url("tcp://localhost:1234").unwrap().port, 1234);
        assert_eq!(parse_url("nao://[::1]:9600").unwrap().host, "::1");
        assert_eq!(
            parse_url("nao://[::1]:9600").unwrap().to_string(),
            "tcp://[::1]:9600"
        );
        let tls = parse_url("tcps://nao.local").unwrap();
        assert_eq!((tls.port, tls.tls), (DEFAULT_TLS_PORT, true));
        assert_eq!(tls.to_string(), "tcps://nao.local:9503");
        assert_eq!(
            parse_url("nao+tls://10.0.0.2:9600").unwrap().to_string(),
            "tcps://10.0.0.2:9600"
        );
        assert!(!parse_url("nao://h").unwrap().tls);
        for bad in ["nao://", "http://x", "nao://h:0", "nao://h:99999", "nao://h:x"] {
            assert!(matches!(parse_url(bad), Err(ClientError::BadUrl { .. })), "{bad}");
        }
    }

    #[test]
    fn constant_signatures_parse() {
        assert_eq!(metaobject_sig().to_string(), METAOBJECT_SIGNATURE);
        assert_eq!(service_info_sig().to_string(), SERVICE_INFO_SIGNATURE);
    }

    #[test]
    fn method_lookup_checks_signatures() {
        let mo = MetaObject {
            methods: vec![MetaMethod {
                id: 107,
                name: "getAngles".into(),
                parameters: "(sb)".into(),
                returns: "[f]".into(),
            }],
        };
        let e = mo
            .method("ALMotion", "getAngles", "(mb)", "[f]")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("getAngles::(sb) -> [f]") && e.contains("expected getAngles::(mb) -> [f]"),
            "{e}"
        );
        assert_eq!(mo.method("ALMotion", "getAngles", "(sb)", "[f]").unwrap(), 107);
        let e = mo
            .method("ALMotion", "wakeUp", "()", "v")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no method \"wakeUp\"") && e.contains("getAngles"),
            "{e}"
        );
    }
}
