//! softgrasp-nao against the real libqi peer (tests/nao_peer/peer.py on PyPI `qi`): connect, look up,
//! metaObject, angles, stiffness, errors from the service, a killed and restarted server, a slow reply.

mod common;

use common::{free_port, Peer};
use serde_json::json;
use softgrasp_hal::clock::WallClock;
use softgrasp_hal::devices::{Arm, DeviceError, LinkState};
use softgrasp_hal::joints::JointAngles;
use softgrasp_nao::client::{parse_url, ClientError, ConnectOptions, Session};
use softgrasp_nao::message::Address;
use softgrasp_nao::signature::Sig;
use softgrasp_nao::value::Value;
use softgrasp_nao::{NaoArm, NaoConfig, NaoError, TlsTrust};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The driver's defaults but a 3 s call timeout: the Python peer on a loaded machine may stall longer
/// than the 500 ms default, which would count as a link loss. The test that measures the timeout sets its own.
fn test_config(url: &str) -> NaoConfig {
    let mut cfg = NaoConfig::new(url);
    cfg.call_timeout = Duration::from_secs(3);
    cfg
}

fn arm(url: &str) -> NaoArm {
    NaoArm::connect(test_config(url), Arc::new(WallClock::new())).unwrap_or_else(|e| panic!("{e}"))
}

fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn session_looks_up_almotion_and_reads_its_metaobject() {
    let peer = Peer::start();
    let s = Session::connect(&parse_url(&peer.url).unwrap(), &ConnectOptions::default()).unwrap();
    let info = s.service("ALMotion").unwrap();
    assert_eq!(info.name, "ALMotion");
    assert!(info.id >= 2, "service id {}", info.id);
    assert!(
        info.endpoints.iter().any(|e| e.contains(&peer.port.to_string())),
        "{:?}",
        info.endpoints
    );
    let mo = s.meta_object(info.id, "ALMotion").unwrap();
    let get = mo.method("ALMotion", "getAngles", "(mb)", "[f]").unwrap();
    // A raw call through the session, by the id the metaObject gave.
    let v = s
        .call(
            Address {
                service: info.id,
                object: 1,
                action: get,
            },
            &Sig::parse("(mb)").unwrap(),
            &Value::Tuple(vec![Value::dyn_string("RElbowRoll"), Value::Bool(false)]),
            &Sig::parse("[f]").unwrap(),
            Duration::from_secs(2),
            "getAngles",
        )
        .unwrap();
    assert_eq!(v.as_list().unwrap().len(), 1);
    // The ServiceDirectory's own metaObject has `service` at 100.
    let sd = s.meta_object(1, "ServiceDirectory").unwrap();
    assert_eq!(
        sd.method(
            "ServiceDirectory",
            "service",
            "(s)",
            softgrasp_nao::client::SERVICE_INFO_SIGNATURE
        )
        .unwrap(),
        100
    );
}

#[test]
fn arm_sets_and_reads_angles_and_ramps_stiffness() {
    let mut peer = Peer::start();
    let mut arm = arm(&peer.url);
    assert_eq!(arm.link(), LinkState::Connected);
    assert_eq!(arm.control_period(), 0.02);
    assert!(arm.describe().starts_with("nao://127.0.0.1:"));
    let s0 = arm.read().unwrap();
    assert_eq!(s0.stiffness, 0.0, "NAO boots limp");
    assert!(!arm.robot_is_wake_up().unwrap());

    // Stiffness goes through stiffnessInterpolation with a ramp time, never setStiffnesses.
    arm.set_stiffness(1.0).unwrap();
    assert_eq!(arm.read().unwrap().stiffness, 1.0);
    let ramps = peer.calls_of("stiffnessInterpolation");
    assert_eq!(ramps.len(), 1);
    let ramp_seconds = ramps[0][2][2].as_f64().unwrap();
    assert!(
        (ramp_seconds - 1.0).abs() < 1e-6,
        "0 -> 1 over 1 s, got {ramp_seconds}"
    );
    assert!(
        peer.calls_of("setStiffnesses").is_empty(),
        "stiffness must never jump"
    );

    let target = JointAngles([0.3, -0.4, 0.5, 0.8, -0.2]);
    arm.command(&target).unwrap();
    // setAngles is pipelined: the call is on the wire when `command` returns, answered later.
    wait_for("the peer to get setAngles", Duration::from_secs(5), || {
        !peer.calls_of("setAngles").is_empty()
    });
    let sent = peer.calls_of("setAngles");
    assert_eq!(sent.len(), 1);
    assert_eq!(
        sent[0][2][0],
        json!([
            "RShoulderPitch",
            "RShoulderRoll",
            "RElbowYaw",
            "RElbowRoll",
            "RWristYaw"
        ])
    );
    assert!(
        (sent[0][2][2].as_f64().unwrap() - 0.5).abs() < 1e-6,
        "bounded fraction: {}",
        sent[0][2][2]
    );
    // The peer's arm moves at 0.5 x NAO's max speeds: ~1.1 rad at 3.6 rad/s takes ~0.3 s.
    wait_for("the arm to reach the target", Duration::from_secs(3), || {
        let m = arm.read().unwrap().measured;
        (0..5).all(|i| (m.0[i] - target.0[i]).abs() < 1e-3)
    });
    let s = arm.read().unwrap();
    assert_eq!(s.commanded, target);
    let st = peer.state();
    assert!(
        (st["angles"]["RElbowRoll"].as_f64().unwrap() - 0.8).abs() < 1e-3,
        "{st}"
    );
    // getAngles asked for the sensors.
    assert!(peer.calls_of("getAngles").iter().all(|c| c[2][1] == json!(true)));

    // wakeUp / rest are there too.
    arm.rest().unwrap();
    assert_eq!(arm.read().unwrap().stiffness, 0.0);
    arm.wake_up().unwrap();
    assert!(arm.robot_is_wake_up().unwrap());
}

#[test]
fn an_error_raised_by_the_service_is_a_refusal_with_its_message() {
    let mut peer = Peer::start();
    let mut arm = arm(&peer.url);
    peer.control(
        json!({"op": "fail", "method": "setAngles", "message": "ALMotion: joint overheated", "count": 1}),
    );
    // setAngles does not wait for its reply: the robot's refusal is what the next call reports.
    arm.command(&JointAngles([0.0, -0.2, 0.0, 0.5, 0.0])).unwrap();
    // The peer may answer a later getAngles first (libqi serves calls on a thread pool).
    let mut reads = 0;
    let e = loop {
        match arm.read() {
            Err(e) => break e,
            Ok(_) if reads < 100 => reads += 1,
            Ok(s) => panic!("the refusal never reached the caller; last reading {s:?}"),
        }
    };
    match &e {
        DeviceError::Refused { reason, .. } => {
            assert!(reason.contains("joint overheated"), "{reason}");
            assert!(reason.contains("setAngles"), "names the refused call: {reason}");
        }
        other => panic!("expected Refused, got {other:?}"),
    }
    // One failed call does not break the link.
    assert_eq!(arm.link(), LinkState::Connected);
    arm.command(&JointAngles([0.0, -0.2, 0.0, 0.5, 0.0])).unwrap();
    arm.read().unwrap();
}

#[test]
fn commands_are_pipelined_and_a_stalled_robot_times_out_instead_of_piling_them_up() {
    let mut peer = Peer::start();
    let mut cfg = test_config(&peer.url);
    cfg.call_timeout = Duration::from_millis(1500);
    let mut arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    arm.read().unwrap();
    // The robot stalls: every setAngles is answered only after 20 s.
    peer.control(json!({"op": "delay", "method": "setAngles", "seconds": 20.0}));
    let t0 = Instant::now();
    for _ in 0..softgrasp_nao::MAX_COMMANDS_IN_FLIGHT {
        arm.command(&JointAngles([0.0, -0.2, 0.0, 0.5, 0.0])).unwrap();
    }
    // None of them waited for its reply (which is 20 s away): they are all in flight together.
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "commands waited: {:?}",
        t0.elapsed()
    );
    // One more cannot be queued: it waits for the oldest, which times out; the timeout stops motion.
    let e = arm.command(&JointAngles([0.0, -0.2, 0.0, 0.5, 0.0])).unwrap_err();
    assert!(matches!(e, DeviceError::Timeout { after_ms: 1500, .. }), "{e:?}");
    assert!(e.is_link_loss(), "a stalled robot stops motion");
    assert!(
        t0.elapsed() >= Duration::from_millis(1500),
        "gave up before the timeout: {:?}",
        t0.elapsed()
    );
}

#[test]
fn a_reading_too_old_to_stand_in_is_waited_for() {
    let mut peer = Peer::start();
    let mut cfg = test_config(&peer.url);
    cfg.read_wait = Duration::from_millis(20);
    cfg.stand_in_max_age = Duration::from_millis(200);
    let mut arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    let first = arm.read().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    // Late (0.5 s, past read_wait) while the last reading is 0.3 s old, past stand_in_max_age.
    peer.control(json!({"op": "delay", "method": "getAngles", "seconds": 0.5}));
    let fresh = arm.read().unwrap();
    assert!(fresh.time > first.time, "a stale reading stood in: {fresh:?}");
}

#[test]
fn a_late_reading_stands_in_with_its_own_time_and_the_fresh_one_is_taken_next() {
    let mut peer = Peer::start();
    let mut cfg = test_config(&peer.url);
    cfg.read_wait = Duration::from_millis(20);
    cfg.stand_in_max_age = Duration::from_secs(2);
    let mut arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    let first = arm.read().unwrap();
    // getAngles now takes 0.6 s: longer than read_wait, shorter than the 3 s call timeout.
    peer.control(json!({"op": "delay", "method": "getAngles", "seconds": 0.6}));
    let late = arm.read().unwrap();
    assert_eq!(
        late.time, first.time,
        "the stand-in is the last reading, stamped when it was taken"
    );
    peer.control(json!({"op": "delay", "method": "getAngles", "seconds": 0.0}));
    // The late replies are taken by a later read (not dropped, not mistaken for another call's).
    wait_for("a fresh reading", Duration::from_secs(10), || {
        arm.read().unwrap().time > first.time
    });
    assert_eq!(arm.link(), LinkState::Connected);
}

#[test]
fn a_slow_reply_times_out_and_the_call_is_cancelled() {
    let mut peer = Peer::start();
    let mut cfg = test_config(&peer.url);
    cfg.call_timeout = Duration::from_millis(200);
    let mut arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    peer.control(json!({"op": "delay", "method": "getAngles", "seconds": 1.0}));
    let t0 = Instant::now();
    let e = arm.read().unwrap_err();
    let took = t0.elapsed();
    assert!(matches!(e, DeviceError::Timeout { after_ms: 200, .. }), "{e:?}");
    assert!(e.is_link_loss(), "a timeout stops motion");
    // Not before the timeout; the upper bound only catches "waited for the late reply" (1 s) or worse.
    assert!(
        took >= Duration::from_millis(200) && took < Duration::from_secs(3),
        "gave up after {took:?}"
    );
    // The late reply (after ~1 s) must not be taken as the answer to a later call.
    peer.control(json!({"op": "delay", "method": "getAngles", "seconds": 0.0}));
    std::thread::sleep(Duration::from_millis(1200));
    let s = arm.read().unwrap();
    assert!(s.measured.0.iter().all(|a| a.is_finite()));
    assert_eq!(arm.link(), LinkState::Connected);
}

#[test]
fn killed_and_restarted_server_reconnects_without_replaying_anything() {
    let port = free_port();
    let peer = Peer::start_with(port, &[]);
    let mut cfg = test_config(&peer.url);
    cfg.backoff_initial = Duration::from_millis(50);
    cfg.backoff_max = Duration::from_millis(400);
    let mut arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    arm.set_stiffness(1.0).unwrap();
    arm.command(&JointAngles([0.1, -0.2, 0.3, 0.5, 0.0])).unwrap();

    peer.kill();
    wait_for("the link to be seen lost", Duration::from_secs(2), || {
        arm.link() != LinkState::Connected
    });
    // While lost, commands fail at once with Disconnected (the engine e-stops on that) and are dropped.
    let stale = JointAngles([1.0, -1.0, 1.0, 1.0, 1.0]);
    for _ in 0..5 {
        let e = arm.command(&stale).unwrap_err();
        assert!(matches!(e, DeviceError::Disconnected { .. }), "{e:?}");
        assert!(e.is_link_loss());
    }
    assert!(arm.read().is_err());
    wait_for("reconnecting", Duration::from_secs(2), || {
        arm.link() == LinkState::Reconnecting
    });

    let mut peer = Peer::start_with(port, &[]);
    wait_for("the link to come back", Duration::from_secs(5), || {
        arm.link() == LinkState::Connected
    });
    // Give a replaying implementation every chance to replay, then check nothing moved.
    std::thread::sleep(Duration::from_millis(300));
    let log = peer.log();
    assert!(
        log.iter()
            .all(|c| c[1] != "setAngles" && c[1] != "changeAngles" && c[1] != "angleInterpolationWithSpeed"),
        "a stale command reached the restarted robot: {log:?}"
    );
    // The new session works; only the command sent after reconnecting arrives.
    arm.set_stiffness(1.0).unwrap();
    let fresh = JointAngles([0.2, -0.3, 0.1, 0.6, 0.0]);
    arm.command(&fresh).unwrap();
    arm.read().unwrap();
    let sent = peer.calls_of("setAngles");
    assert_eq!(sent.len(), 1, "{sent:?}");
    let angles: Vec<f64> = sent[0][2][1]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (a, b) in angles.iter().zip(fresh.0) {
        assert!((a - b).abs() < 1e-6, "{angles:?} vs {fresh:?}");
    }
}

#[test]
fn clear_errors_for_wrong_host_refused_port_missing_service_and_mismatched_signature() {
    let clock = || Arc::new(WallClock::new());
    let connect = |url: &str| {
        NaoArm::connect(test_config(url), clock())
            .err()
            .map(|e| e.to_string())
    };

    let e = connect("nao://no-such-robot.invalid").unwrap();
    assert!(e.contains("cannot resolve host \"no-such-robot.invalid\""), "{e}");

    let port = free_port();
    let e = connect(&format!("nao://127.0.0.1:{port}")).unwrap();
    assert!(
        e.contains("connection refused by 127.0.0.1") && e.contains("is NAOqi running"),
        "{e}"
    );

    // TLS without a trust decision is refused before anything is sent.
    let e = connect("tcps://127.0.0.1:9503").unwrap();
    assert!(
        e.contains("--nao-cert FILE") && e.contains("--nao-insecure"),
        "{e}"
    );

    let peer = Peer::start_with(0, &["--service-name", "ALMotionNot"]);
    let e = NaoArm::connect(test_config(&peer.url), clock()).err().unwrap();
    assert!(
        matches!(e, NaoError::Client(ClientError::ServiceNotFound { .. })),
        "{e:?}"
    );
    let e = e.to_string();
    assert!(e.contains("no service \"ALMotion\""), "{e}");
    drop(peer);

    let peer = Peer::start_with(0, &["--mismatch"]);
    let e = NaoArm::connect(test_config(&peer.url), clock()).err().unwrap();
    assert!(
        matches!(e, NaoError::Client(ClientError::SignatureMismatch { .. })),
        "{e:?}"
    );
    let e = e.to_string();
    assert!(
        e.contains("getAngles::(sb) -> [f]") && e.contains("expected getAngles::(mb) -> [f]"),
        "{e}"
    );
}

fn tls_config(url: &str, trust: TlsTrust) -> NaoConfig {
    let mut cfg = test_config(url);
    cfg.connect.tls_trust = trust;
    cfg
}

#[test]
fn tls_with_the_pinned_certificate_drives_the_arm() {
    let mut peer = common::start_tls(0, &[]);
    assert!(peer.url.starts_with("tcps://127.0.0.1:"), "{}", peer.url);
    let (cert, _) = common::tls_files("robot");
    let mut arm = NaoArm::connect(
        tls_config(&peer.url, TlsTrust::Pinned(cert)),
        Arc::new(WallClock::new()),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        arm.describe().starts_with("nao+tls://127.0.0.1:"),
        "{}",
        arm.describe()
    );
    arm.set_stiffness(1.0).unwrap();
    let target = JointAngles([0.2, -0.3, 0.4, 0.7, 0.1]);
    arm.command(&target).unwrap();
    wait_for(
        "the arm to reach the target over TLS",
        Duration::from_secs(3),
        || {
            let m = arm.read().unwrap().measured;
            (0..5).all(|i| (m.0[i] - target.0[i]).abs() < 1e-3)
        },
    );
    let st = peer.state();
    assert!(
        (st["angles"]["RElbowRoll"].as_f64().unwrap() - 0.7).abs() < 1e-3,
        "{st}"
    );
    assert_eq!(peer.calls_of("setAngles").len(), 1);
}

#[test]
fn tls_refuses_an_unpinned_certificate_and_explains_each_failure() {
    let clock = || Arc::new(WallClock::new());
    let peer = common::start_tls(0, &[]);
    let connect = |trust: TlsTrust| NaoArm::connect(tls_config(&peer.url, trust), clock());

    let (other, _) = common::tls_files("other");
    let e = connect(TlsTrust::Pinned(other.clone()))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("presented a certificate other than the one in") && e.contains("other.pem"),
        "{e}"
    );
    let e = connect(TlsTrust::Pinned("/no/such/cert.pem".into()))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("cannot read the robot certificate file /no/such/cert.pem"),
        "{e}"
    );
    // A key is not a certificate.
    let (_, key) = common::tls_files("robot");
    let e = connect(TlsTrust::Pinned(key)).err().unwrap().to_string();
    assert!(e.contains("no PEM certificate"), "{e}");

    // The explicit insecure choice connects to whatever certificate is there.
    let mut arm = connect(TlsTrust::AnyCertificate).unwrap_or_else(|e| panic!("{e}"));
    assert!(arm.read().unwrap().measured.0.iter().all(|a| a.is_finite()));
    drop(arm);

    // TLS toward a plain qi port: a clear handshake error within the connect timeout, no hang.
    let plain = Peer::start();
    let mut cfg = tls_config(
        &format!("tcps://127.0.0.1:{}", plain.port),
        TlsTrust::AnyCertificate,
    );
    cfg.connect.connect_timeout = Duration::from_millis(500);
    let t0 = Instant::now();
    let e = NaoArm::connect(cfg, clock()).err().unwrap().to_string();
    assert!(e.contains("TLS handshake failed"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(3), "took {:?}", t0.elapsed());
}

#[test]
fn tls_link_killed_and_restarted_reconnects_without_replay() {
    let port = free_port();
    let peer = common::start_tls(port, &[]);
    let (cert, _) = common::tls_files("robot");
    let mut cfg = tls_config(&peer.url, TlsTrust::Pinned(cert));
    cfg.backoff_initial = Duration::from_millis(50);
    cfg.backoff_max = Duration::from_millis(400);
    let mut arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    arm.command(&JointAngles([0.1, -0.2, 0.3, 0.5, 0.0])).unwrap();
    peer.kill();
    wait_for("the TLS link to be seen lost", Duration::from_secs(2), || {
        arm.link() != LinkState::Connected
    });
    let e = arm.command(&JointAngles([1.0, -1.0, 1.0, 1.0, 1.0])).unwrap_err();
    assert!(e.is_link_loss(), "{e:?}");
    let mut peer = common::start_tls(port, &[]);
    wait_for("the TLS link to come back", Duration::from_secs(5), || {
        arm.link() == LinkState::Connected
    });
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        peer.calls_of("setAngles").is_empty(),
        "a stale command was replayed"
    );
    assert!(arm.read().is_ok());
}

#[test]
fn reconnect_attempts_back_off_exponentially_up_to_the_cap() {
    let port = free_port();
    let peer = Peer::start_with(port, &[]);
    let mut cfg = test_config(&peer.url);
    cfg.backoff_initial = Duration::from_millis(50);
    cfg.backoff_max = Duration::from_millis(400);
    let arm = NaoArm::connect(cfg, Arc::new(WallClock::new())).unwrap();
    peer.kill();
    // In the robot's place, a listener that takes each attempt and hangs up at once: every reconnect
    // fails at the handshake, and the times of the attempts show the backoff.
    let listener = std::net::TcpListener::bind(("127.0.0.1", port)).expect("rebind the peer's port");
    let t0 = Instant::now();
    let watch = Duration::from_millis(3000);
    // A blocking accept on its own thread stamps each attempt as it arrives (a polling loop would add
    // its own sleeps, and lose whole slices to a loaded machine).
    let acceptor = std::thread::spawn(move || {
        let mut attempts = Vec::new();
        for s in listener.incoming() {
            let at = t0.elapsed();
            if at >= watch {
                break;
            }
            if let Ok(s) = s {
                attempts.push(at.as_secs_f64());
                drop(s);
            }
        }
        attempts
    });
    std::thread::sleep(watch.saturating_sub(t0.elapsed()));
    assert_eq!(arm.link(), LinkState::Reconnecting);
    // Wake the acceptor in case the arm's next attempt is not due yet; it sees the time is up and ends.
    let _wake = std::net::TcpStream::connect(("127.0.0.1", port));
    let attempts = acceptor.join().expect("acceptor thread");
    let gaps: Vec<f64> = attempts.windows(2).map(|w| w[1] - w[0]).collect();
    // 50 ms doubling to the 400 ms cap: ~0.1, 0.2, 0.4, 0.4, ... -> 7-10 attempts in 3 s, not 60 (a loaded
    // machine may stretch the gaps, hence only 4 at least: enough to see the ramp reach the cap).
    assert!(
        (4..=14).contains(&attempts.len()),
        "{} attempts: {attempts:?}",
        attempts.len()
    );
    assert!(
        // One gap stretched by load may be followed by a nominal one: compare against the cap at most.
        gaps.windows(2).all(|w| w[1] >= w[0].min(0.4) - 0.05),
        "the wait never shrinks (50 ms tolerance): {gaps:?}"
    );
    assert!(
        gaps.iter().skip(2).all(|g| (0.3..1.5).contains(g)),
        "gaps after the ramp should sit at the 400 ms cap: {gaps:?}"
    );
    assert!(gaps[0] < gaps[2], "the wait grows: {gaps:?}");
}
