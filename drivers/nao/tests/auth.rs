//! Login with user and token, against a scripted server.
//!
//! Why not the libqi peer: the PyPI `qi` binding cannot make a server demand authentication (its
//! `qi.Session()` has `setClientAuthenticatorFactory` for the client side only; libqi's
//! `Session::setAuthProviderFactory` is not exposed), so the server side here is a script speaking the
//! exchange libqi's `authenticate` defines: a `{sm}` capability map in, a `{sm}` map out carrying
//! `__qi_auth_state` (1 error + `__qi_auth_err_reason`, 2 continue + `auth_newToken`, 3 done). The
//! frames go through the same codec that the captured-frame fixtures check against the real peer.

use softgrasp_nao::client::{parse_url, ClientError, ConnectOptions, Credentials, Session};
use softgrasp_nao::message::{Message, MessageType};
use softgrasp_nao::signature::Sig;
use softgrasp_nao::value::{decode_all, encode, Value};
use std::net::TcpListener;
use std::sync::mpsc;
use std::thread::JoinHandle;

fn caps_sig() -> Sig {
    Sig::parse("{sm}").unwrap()
}

/// One reply of the script: the `__qi_auth_state` and extra string entries.
struct Answer {
    state: u32,
    extra: Vec<(&'static str, &'static str)>,
}

/// One authenticate request as the server received it: key -> value (undynamic).
type Request = Vec<(String, Value)>;

/// Serve one connection: answer the authenticate calls with `answers` in order, send every request
/// received (decoded) back to the test, then hold the socket until the client closes it.
fn script(answers: Vec<Answer>) -> (String, mpsc::Receiver<Request>, JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("nao://{}", listener.local_addr().unwrap());
    let (tx, rx) = mpsc::channel();
    let server = std::thread::spawn(move || {
        let (mut sock, _) = listener.accept().unwrap();
        for answer in answers {
            let Ok(call) = Message::read_from(&mut sock) else {
                return;
            };
            assert_eq!(call.kind, MessageType::Call);
            assert_eq!(
                (call.address.service, call.address.object, call.address.action),
                (0, 0, 8),
                "authenticate is service 0, object 0, action 8"
            );
            let v = decode_all(&caps_sig(), &call.payload, "authenticate request").unwrap();
            let entries: Request = v
                .as_map()
                .unwrap()
                .iter()
                .map(|(k, v)| (k.as_str().unwrap().to_string(), v.undynamic().clone()))
                .collect();
            tx.send(entries).unwrap();
            let mut map = vec![(
                Value::String("__qi_auth_state".into()),
                Value::Dynamic(Sig::UInt32, Box::new(Value::UInt32(answer.state))),
            )];
            for (k, s) in answer.extra {
                map.push((Value::String(k.into()), Value::dyn_string(s)));
            }
            let mut payload = Vec::new();
            encode(&caps_sig(), &Value::Map(map), &mut payload).unwrap();
            let reply = Message::new(call.id, MessageType::Reply, call.address, payload);
            std::io::Write::write_all(&mut sock, &reply.to_bytes().unwrap()).unwrap();
        }
        // Keep the connection until the client drops it.
        let _ = Message::read_from(&mut sock);
    });
    (url, rx, server)
}

fn connect(url: &str, credentials: Option<(&str, &str)>) -> Result<Session, ClientError> {
    let options = ConnectOptions {
        credentials: credentials.map(|(user, token)| Credentials {
            user: user.into(),
            token: token.into(),
        }),
        ..ConnectOptions::default()
    };
    Session::connect(&parse_url(url).unwrap(), &options)
}

fn get<'a>(entries: &'a [(String, Value)], key: &str) -> Option<&'a Value> {
    entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
}

#[test]
fn credentials_travel_with_the_capabilities_and_a_done_state_opens_the_session() {
    let (url, rx, server) = script(vec![Answer {
        state: 3,
        extra: vec![],
    }]);
    let s = connect(&url, Some(("nao", "s3cret"))).unwrap();
    let first = rx.recv().unwrap();
    assert_eq!(get(&first, "auth_user").and_then(Value::as_str), Some("nao"));
    assert_eq!(get(&first, "auth_token").and_then(Value::as_str), Some("s3cret"));
    assert_eq!(get(&first, "ClientServerSocket"), Some(&Value::Bool(true)));
    assert_eq!(s.issued_token(), None);
    drop(s);
    server.join().unwrap();
}

#[test]
fn a_rotated_token_is_used_at_once_and_kept() {
    let (url, rx, server) = script(vec![
        Answer {
            state: 2,
            extra: vec![("auth_newToken", "fresh-token")],
        },
        Answer {
            state: 3,
            extra: vec![],
        },
    ]);
    let s = connect(&url, Some(("nao", "nao"))).unwrap();
    let first = rx.recv().unwrap();
    assert_eq!(get(&first, "auth_token").and_then(Value::as_str), Some("nao"));
    let second = rx.recv().unwrap();
    assert_eq!(get(&second, "auth_user").and_then(Value::as_str), Some("nao"));
    assert_eq!(
        get(&second, "auth_token").and_then(Value::as_str),
        Some("fresh-token")
    );
    assert_eq!(s.issued_token(), Some("fresh-token"));
    drop(s);
    server.join().unwrap();
}

#[test]
fn a_refused_login_names_the_robots_reason() {
    let (url, _rx, server) = script(vec![Answer {
        state: 1,
        extra: vec![("__qi_auth_err_reason", "invalid token for user nao")],
    }]);
    let e = connect(&url, Some(("nao", "wrong"))).err().unwrap();
    assert!(matches!(e, ClientError::Auth { .. }), "{e:?}");
    let text = e.to_string();
    assert!(
        text.contains("authentication failed") && text.contains("invalid token for user nao"),
        "{text}"
    );
    server.join().unwrap();
}

#[test]
fn a_robot_asking_for_login_without_credentials_says_which_variables_to_set() {
    let (url, _rx, server) = script(vec![Answer {
        state: 2,
        extra: vec![],
    }]);
    let e = connect(&url, None).err().unwrap().to_string();
    assert!(
        e.contains("SOFTGRASP_NAO_USER") && e.contains("SOFTGRASP_NAO_TOKEN"),
        "{e}"
    );
    server.join().unwrap();
}

#[test]
fn a_robot_that_never_finishes_the_login_is_an_error_not_a_loop() {
    let (url, _rx, server) = script(vec![
        Answer {
            state: 2,
            extra: vec![("auth_newToken", "t1")],
        },
        Answer {
            state: 2,
            extra: vec![("auth_newToken", "t2")],
        },
    ]);
    let e = connect(&url, Some(("nao", "nao"))).err().unwrap().to_string();
    assert!(e.contains("rotated the token a second time"), "{e}");
    server.join().unwrap();
}
