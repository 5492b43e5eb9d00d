//! `softgrasp arm read|move|rest` and `softgrasp run` with `--robot nao://` and `tcps://`: the real binary
//! speaking qi to the real libqi peer (tests/nao_peer/peer.py on PyPI `qi`), checked on the peer's side:
//! the arm really moved, or really did not.

#[path = "../drivers/nao/tests/common/mod.rs"]
mod common;

use common::{free_port, Peer};
use std::io::Write;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const JOINTS: [&str; 5] = [
    "RShoulderPitch",
    "RShoulderRoll",
    "RElbowYaw",
    "RElbowRoll",
    "RWristYaw",
];

fn bin() -> Command {
    // A 3 s call timeout instead of 500 ms: the Python peer on a loaded machine may stall longer than
    // that, which would count as a link loss and latch the e-stop. Only the stall test measures it.
    bin_with_call_timeout(3000)
}

fn bin_with_call_timeout(ms: u64) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_softgrasp"));
    c.args(["--nao-call-timeout", &ms.to_string()]);
    c.env(
        "SOFTGRASP_LOG_DIR",
        std::env::temp_dir().join("softgrasp-arm-nao-cli-test-logs"),
    )
    .env_remove("SOFTGRASP_NAO_USER")
    .env_remove("SOFTGRASP_NAO_TOKEN");
    c
}

fn softgrasp(args: &[&str]) -> Output {
    bin().args(args).output().expect("the softgrasp binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "exit {:?}, stderr: {}", o.status, stderr(o));
    serde_json::from_str(stdout(o).trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {}", stdout(o)))
}

/// The peer's joint positions, in NAO's order.
fn peer_angles(peer: &mut Peer) -> [f64; 5] {
    let st = peer.state();
    JOINTS.map(|j| st["angles"][j].as_f64().unwrap_or_else(|| panic!("{j} in {st}")))
}

fn peer_stiffness(peer: &mut Peer) -> f64 {
    let st = peer.state();
    JOINTS
        .iter()
        .map(|j| st["stiffness"][j].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min)
}

fn assert_near(got: [f64; 5], want: [f64; 5], tol: f64, what: &str) {
    for i in 0..5 {
        assert!(
            (got[i] - want[i]).abs() < tol,
            "{what}: {} is {} rad, want {} (all: {got:?})",
            JOINTS[i],
            got[i],
            want[i]
        );
    }
}

fn read_json(robot: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["arm", "read", "--robot", robot, "--json"];
    args.extend_from_slice(extra);
    json(&softgrasp(&args))
}

fn joints_of(v: &serde_json::Value) -> [f64; 5] {
    let obj = v["joints"]
        .as_object()
        .unwrap_or_else(|| panic!("no joints in {v}"));
    assert_eq!(obj.len(), 5, "{v}");
    JOINTS.map(|j| obj[j].as_f64().unwrap())
}

#[test]
fn read_move_and_rest_drive_the_peers_arm() {
    let mut peer = Peer::start();
    let robot = peer.url.clone();

    // read: the peer's arm, limp, where it booted.
    let v = read_json(&robot, &[]);
    assert!(
        v["robot"].as_str().unwrap().starts_with("nao://127.0.0.1:"),
        "{v}"
    );
    assert_near(joints_of(&v), peer_angles(&mut peer), 1e-3, "arm read");
    assert_eq!(v["stiffness"].as_f64(), Some(0.0), "{v}");

    // move: stiffness ramped first, then a stream of setAngles; the peer's arm ends at the target.
    let target = [0.3, -0.4, 0.5, 0.8, -0.2];
    let o = softgrasp(&[
        "arm",
        "move",
        "--robot",
        &robot,
        "--joints",
        "0.3,-0.4,0.5,0.8,-0.2",
        "--speed",
        "0.5",
    ]);
    assert!(o.status.success(), "exit {:?}\nstderr: {}", o.status, stderr(&o));
    assert!(stderr(&o).contains("ramping it to 1.0"), "{}", stderr(&o));
    assert_near(peer_angles(&mut peer), target, 0.01, "after arm move");
    assert!(peer_stiffness(&mut peer) > 0.99);
    assert!(!peer.calls_of("stiffnessInterpolation").is_empty());
    assert!(
        peer.calls_of("setStiffnesses").is_empty(),
        "stiffness must ramp, never jump"
    );
    let streamed = peer.calls_of("setAngles").len();
    assert!(
        streamed > 10,
        "a move streams targets each period, got {streamed}"
    );
    assert_near(
        joints_of(&read_json(&robot, &[])),
        target,
        0.01,
        "arm read after the move",
    );

    // rest: the engine's rest pose, then limp.
    let o = softgrasp(&["arm", "rest", "--robot", &robot]);
    assert!(o.status.success(), "exit {:?}\nstderr: {}", o.status, stderr(&o));
    assert_near(
        peer_angles(&mut peer),
        [1.4, -0.15, 1.2, 0.5, 0.0],
        0.01,
        "after arm rest",
    );
    assert!(peer_stiffness(&mut peer) < 1e-6, "limp after rest");
}

#[test]
fn a_move_outside_the_safety_margins_is_refused_and_the_robot_hears_nothing() {
    let mut peer = Peer::start();
    let before = peer_angles(&mut peer);
    for (joints, joint) in [
        // Inside RShoulderRoll's limit (0.314) but inside the 2° margin band.
        ("0,0.3,0,0.5,0", "RShoulderRoll"),
        // Past RShoulderPitch's limit.
        ("3.0,-0.2,0,0.5,0", "RShoulderPitch"),
    ] {
        let o = softgrasp(&["arm", "move", "--robot", &peer.url, "--joints", joints]);
        let err = stderr(&o);
        assert!(!o.status.success(), "{joints} was accepted");
        assert!(
            err.contains("arm move refused") && err.contains(joint) && err.contains("nothing was sent"),
            "{joints}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    let log = peer.log();
    assert!(
        log.iter()
            .all(|c| c[1] != "setAngles" && c[1] != "stiffnessInterpolation"),
        "a refused move reached the robot: {log:?}"
    );
    assert_near(peer_angles(&mut peer), before, 1e-9, "after refused moves");
}

#[test]
fn connection_errors_are_clear_and_quick() {
    let port = free_port();
    let cases = [
        (
            format!("nao://127.0.0.1:{port}"),
            "connection refused by 127.0.0.1",
        ),
        (
            "nao://no-such-robot.invalid".to_string(),
            "cannot resolve host \"no-such-robot.invalid\"",
        ),
        (format!("tcps://127.0.0.1:{port}"), "--nao-cert FILE"),
        (format!("ftp://127.0.0.1:{port}"), "--robot ftp://"),
    ];
    for (robot, want) in cases {
        let t0 = Instant::now();
        let o = softgrasp(&["arm", "read", "--robot", &robot, "--json"]);
        let took = t0.elapsed();
        let refused_port = want.starts_with("connection refused");
        let err = stderr(&o);
        assert!(!o.status.success(), "{robot}: exit 0");
        assert!(err.contains(want), "{robot}: {err}");
        assert!(!err.contains("panicked"), "{robot}: {err}");
        assert!(stdout(&o).trim().is_empty(), "{robot}: {}", stdout(&o));
        // A refused port must fail at once, not after retries; only that case is timed (the DNS case
        // depends on the resolver, and CI has no network).
        if refused_port {
            assert!(took < Duration::from_secs(5), "{robot}: took {took:?}");
        }
    }

    let peer = Peer::start_with(0, &["--service-name", "ALMotionNot"]);
    let o = softgrasp(&["arm", "read", "--robot", &peer.url]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no service \"ALMotion\""), "{}", stderr(&o));
    drop(peer);

    let peer = Peer::start_with(0, &["--mismatch"]);
    let o = softgrasp(&["arm", "read", "--robot", &peer.url]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("getAngles::(sb) -> [f]") && err.contains("expected getAngles::(mb) -> [f]"),
        "{err}"
    );
}

#[test]
fn tls_robot_with_its_certificate_or_the_explicit_insecure_option() {
    let mut peer = common::start_tls(0, &[]);
    let (cert, _) = common::tls_files("robot");
    let cert = cert.display().to_string();
    let v = read_json(&peer.url, &["--nao-cert", &cert]);
    assert!(
        v["robot"].as_str().unwrap().starts_with("nao+tls://127.0.0.1:"),
        "{v}"
    );
    assert_near(joints_of(&v), peer_angles(&mut peer), 1e-3, "arm read over TLS");

    let o = softgrasp(&["arm", "read", "--robot", &peer.url, "--nao-insecure", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("--nao-insecure"), "{}", stderr(&o));

    let (other, _) = common::tls_files("other");
    let o = softgrasp(&[
        "arm",
        "read",
        "--robot",
        &peer.url,
        "--nao-cert",
        &other.display().to_string(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("a certificate other than the one in"),
        "{}",
        stderr(&o)
    );
}

fn wait_exit(child: &mut Child, limit: Duration) -> Output {
    let t0 = Instant::now();
    loop {
        if child.try_wait().expect("try_wait").is_some() {
            break;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let took = t0.elapsed();
    let o = std::mem::replace(child, Command::new("true").spawn().expect("true"));
    let out = o.wait_with_output().expect("output");
    assert!(took < limit, "still running after {took:?}: {}", stderr(&out));
    out
}

/// A slow `arm move` on `peer`'s arm, returned once the robot has had 5 setAngles of it.
fn start_slow_move(mut softgrasp: Command, peer: &mut Peer) -> Child {
    let child = softgrasp
        .args([
            "arm",
            "move",
            "--robot",
            &peer.url,
            "--joints",
            "0.3,-0.4,0.5,0.8,-0.2",
            "--speed",
            "0.05",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn softgrasp");
    let t0 = Instant::now();
    while peer.calls_of("setAngles").len() < 5 {
        assert!(t0.elapsed() < Duration::from_secs(15), "the move never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

#[test]
fn losing_the_robot_mid_move_latches_the_estop_and_exits_with_the_reason() {
    let mut peer = Peer::start();
    let mut child = start_slow_move(bin(), &mut peer);
    peer.kill();
    let o = wait_exit(&mut child, Duration::from_secs(10));
    let err = stderr(&o);
    assert!(!o.status.success(), "exit 0 after losing the robot: {err}");
    assert!(err.contains("E-STOP: arm lost"), "{err}");
    // Whichever notices first, the engine's read (the script stops on the latched e-stop) or the move's
    // own command (the job fails on the lost link, and latches the e-stop itself), the exit names it.
    assert!(
        err.contains("e-stop is latched") || err.contains("job `move` failed: nao://"),
        "{err}"
    );
    assert!(err.contains("not connected") || err.contains("arm lost"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn the_link_state_shows_lost_reconnecting_and_connected_again() {
    let port = free_port();
    let peer = Peer::start_with(port, &[]);
    let mut child = bin()
        .args(["run", "-", "--robot", &peer.url, "--json"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn softgrasp run -");
    let mut stdin = child.stdin.take().expect("stdin");
    let mut say = |line: &str| {
        writeln!(stdin, "{line}").expect("write to softgrasp");
        stdin.flush().expect("flush");
    };
    // stdout line by line on a thread, so the test can wait for each check to have run.
    let out = child.stdout.take().expect("stdout");
    let (tx, lines) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let wait_passed = |what: &str, seen: &mut Vec<String>| {
        let end = Instant::now() + Duration::from_secs(30);
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let line = lines
                .recv_timeout(left)
                .unwrap_or_else(|e| panic!("no expect_passed for {what} ({e:?}); stdout so far: {seen:?}"));
            let v: serde_json::Value =
                serde_json::from_str(&line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
            seen.push(line);
            if v["event"] == "expect_passed" {
                return;
            }
        }
    };
    say("expect devices.arm_link == connected");
    // Killed only once the binary has connected and said so.
    wait_passed("connected at the start", &mut seen);
    peer.kill();
    std::thread::sleep(Duration::from_millis(1500));
    say("expect devices.arm_link == reconnecting");
    wait_passed("reconnecting after the kill", &mut seen);
    let peer = Peer::start_with(port, &[]);
    // Backoff doubles from 0.1 s to the 5 s cap while refused: the next attempt comes within ~5 s of the
    // restart, and the restarted peer may itself take a while on a loaded machine.
    say("wait 15");
    say("expect devices.arm_link == connected");
    say("quit");
    // End of the script: the binary has read `quit` anyway.
    drop(stdin);
    let o = wait_exit(&mut child, Duration::from_secs(40));
    reader.join().expect("stdout reader");
    seen.extend(lines.try_iter());
    assert!(
        o.status.success(),
        "exit {:?}\nstdout: {seen:?}\nstderr: {}",
        o.status,
        stderr(&o)
    );
    // All three checks passed, in order: connected, reconnecting, connected.
    let passed: Vec<serde_json::Value> = seen
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["event"] == "expect_passed")
        .collect();
    assert_eq!(passed.len(), 3, "{seen:?}");
    drop(peer);
}

#[test]
fn a_robot_that_stalls_mid_move_latches_the_estop_and_exits_with_the_reason() {
    let mut peer = Peer::start();
    // A short call timeout (1 s): the stall is what this test measures.
    let mut child = start_slow_move(bin_with_call_timeout(1000), &mut peer);
    // The robot stops answering but keeps the connection open (a hung NAOqi, a saturated link).
    peer.control(serde_json::json!({"op": "delay", "method": "setAngles", "seconds": 60.0}));
    peer.control(serde_json::json!({"op": "delay", "method": "getAngles", "seconds": 60.0}));
    let before = peer.calls_of("setAngles").len();
    let o = wait_exit(&mut child, Duration::from_secs(40));
    let err = stderr(&o);
    assert!(!o.status.success(), "exit 0 on a stalled robot: {err}");
    assert!(err.contains("E-STOP"), "the e-stop latched: {err}");
    assert!(
        err.contains("no answer within 1000 ms"),
        "the operator is told why: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // Commands do not pile up behind the stall: at most the in-flight bound, then the oldest's timeout
    // stops the loop.
    let after = peer.calls_of("setAngles").len() - before;
    assert!(
        after <= 2 * softgrasp_nao::MAX_COMMANDS_IN_FLIGHT,
        "{after} setAngles were sent into the stall"
    );
}

/// `softgrasp run SCRIPT --robot URL --json` with `script` on stdin: (success, events, stderr).
fn run_on_robot(robot: &str, script: &str, extra: &[&str]) -> (bool, Vec<serde_json::Value>, String) {
    let mut child = bin()
        .args(["run", "-", "--robot", robot, "--json"])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("softgrasp runs");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(script.as_bytes())
        .expect("script");
    let o = wait_exit(&mut child, Duration::from_secs(60));
    let events = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    (o.status.success(), events, stderr(&o))
}

#[test]
fn a_real_arm_is_never_paired_with_the_simulated_camera() {
    let mut peer = Peer::start();
    let start = peer_angles(&mut peer);
    // With models, so that what is refused is the camera, not the missing models.
    let models = common::workspace_root().join("sessions/grasp");
    for (line, what) in [
        ("babble ik samples=5", "babble ik"),
        ("reach pose=0.1,0,0.6,0,0,0", "reach"),
        ("grasp target=1", "grasp"),
    ] {
        for camera in [&[][..], &["--camera", "sim-render"][..]] {
            let script = format!("load {}\n{line}\n", models.display());
            let (ok, events, err) = run_on_robot(&peer.url, &script, camera);
            assert!(!ok, "`{line}` with {camera:?} must be refused: {events:?}");
            let failed = events
                .iter()
                .find(|e| e["event"] == "script_failed")
                .unwrap_or_else(|| panic!("no script_failed: {events:?}"));
            let reason = failed["reason"].as_str().unwrap();
            assert!(
                reason.contains(&format!("`{what}"))
                    && reason.contains("refused")
                    && reason.contains("--camera"),
                "{reason}"
            );
            // It was refused before it started: no job but the load, no motion.
            assert!(
                !events
                    .iter()
                    .any(|e| e["event"] == "job_started" && e["job"] != "load"),
                "{events:?}"
            );
            assert!(
                err.contains("--camera SOURCE"),
                "the warning at start names --camera: {err}"
            );
        }
    }
    // The arm never moved.
    assert_near(peer_angles(&mut peer), start, 1e-6, "the arm after the refusals");
    // `eval` measures simulated worlds: with a real arm it is refused, naming what to do instead.
    let o = softgrasp(&["eval", "reach", "--trials", "1", "--robot", &peer.url]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("eval refused") && e.contains("--camera"), "{e}");
}
