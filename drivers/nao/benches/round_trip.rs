//! Benchmark against the real libqi peer on loopback; prints a table.
//!
//! 1. setAngles + getAngles round trip (two sequential calls through the session), the same over TLS
//!    (through the peer's Python TLS front end, an extra hop a robot does not have), and the arm's own
//!    control step (`command` = setAngles, then `read` = getAngles + getStiffnesses in flight together).
//! 2. A 100 Hz command stream (command + read each period) held for SOFTGRASP_BENCH_STREAM_SECONDS
//!    (default 60 s), counting periods that start more than 5 ms late.
//!
//! The client's threads run SCHED_FIFO as under `softgrasp --realtime` (SOFTGRASP_BENCH_REALTIME=0 keeps
//! default scheduling); the peer, standing in for the robot, keeps normal scheduling.
//!
//! Run: `cargo bench -p softgrasp-nao --bench round_trip`

#[path = "../tests/common/mod.rs"]
mod common;

use softgrasp_hal::clock::WallClock;
use softgrasp_hal::devices::Arm;
use softgrasp_hal::joints::JointAngles;
use softgrasp_nao::client::{parse_url, ConnectOptions, Session};
use softgrasp_nao::message::Address;
use softgrasp_nao::signature::Sig;
use softgrasp_nao::value::Value;
use softgrasp_nao::{NaoArm, NaoConfig, TlsTrust};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

fn row(name: &str, mut us: Vec<f64>) {
    us.sort_by(|a, b| a.total_cmp(b));
    println!(
        "| {name:<44} | {:>6} | {:>8.1} | {:>8.1} | {:>8.1} | {:>8.1} |",
        us.len(),
        percentile(&us, 0.5),
        percentile(&us, 0.9),
        percentile(&us, 0.99),
        us[us.len() - 1]
    );
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing useful: run only under bench.
    if !std::env::args().any(|a| a == "--bench") {
        println!("round_trip: run with `cargo bench -p softgrasp-nao --bench round_trip`");
        return;
    }
    let iterations = 2000;
    let peer = common::Peer::start();
    // After the peer (the robot's stand-in keeps normal scheduling), before any connection: the client's
    // reader and supervisor threads inherit the policy, as under `softgrasp --realtime`.
    if std::env::var("SOFTGRASP_BENCH_REALTIME").as_deref() != Ok("0") {
        let priority = softgrasp_nao::realtime::DEFAULT_PRIORITY;
        if let Err(e) = softgrasp_nao::realtime::promote_current_thread(priority) {
            eprintln!("default scheduling: {e}");
        }
    }
    println!("client threads: {}", softgrasp_nao::realtime::current_policy());

    // 1a. The two calls through a bare session.
    let session = Session::connect(&parse_url(&peer.url).unwrap(), &ConnectOptions::default()).unwrap();
    let info = session.service("ALMotion").unwrap();
    let mo = session.meta_object(info.id, "ALMotion").unwrap();
    let addr = |action| Address {
        service: info.id,
        object: 1,
        action,
    };
    let set = addr(mo.method("ALMotion", "setAngles", "(mmf)", "v").unwrap());
    let get = addr(mo.method("ALMotion", "getAngles", "(mb)", "[f]").unwrap());
    let (mmf, mb, void, floats) = (
        Sig::parse("(mmf)").unwrap(),
        Sig::parse("(mb)").unwrap(),
        Sig::Void,
        Sig::parse("[f]").unwrap(),
    );
    let names = Value::dyn_strings([
        "RShoulderPitch",
        "RShoulderRoll",
        "RElbowYaw",
        "RElbowRoll",
        "RWristYaw",
    ]);
    let timeout = Duration::from_secs(1);
    let mut rt = Vec::with_capacity(iterations);
    for i in 0..iterations + 100 {
        let a = 0.1 * ((i % 10) as f32);
        let t0 = Instant::now();
        session
            .call(
                set,
                &mmf,
                &Value::Tuple(vec![
                    names.clone(),
                    Value::dyn_floats([a, -0.2, 0.0, 0.5, 0.0]),
                    Value::Float(0.5),
                ]),
                &void,
                timeout,
                "setAngles",
            )
            .unwrap();
        session
            .call(
                get,
                &mb,
                &Value::Tuple(vec![names.clone(), Value::Bool(true)]),
                &floats,
                timeout,
                "getAngles",
            )
            .unwrap();
        if i >= 100 {
            rt.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    drop(session);

    // 1c. The same over TLS (pinned certificate), through the peer's TLS front end.
    let tls_peer = common::start_tls(0, &[]);
    let options = ConnectOptions {
        tls_trust: TlsTrust::Pinned(common::tls_files("robot").0),
        ..ConnectOptions::default()
    };
    let tls = Session::connect(&parse_url(&tls_peer.url).unwrap(), &options).unwrap();
    let tls_info = tls.service("ALMotion").unwrap();
    let tls_mo = tls.meta_object(tls_info.id, "ALMotion").unwrap();
    let tls_addr = |action| Address {
        service: tls_info.id,
        object: 1,
        action,
    };
    let tls_set = tls_addr(tls_mo.method("ALMotion", "setAngles", "(mmf)", "v").unwrap());
    let tls_get = tls_addr(tls_mo.method("ALMotion", "getAngles", "(mb)", "[f]").unwrap());
    let mut tls_rt = Vec::with_capacity(iterations);
    for i in 0..iterations + 100 {
        let a = 0.1 * ((i % 10) as f32);
        let t0 = Instant::now();
        tls.call(
            tls_set,
            &mmf,
            &Value::Tuple(vec![
                names.clone(),
                Value::dyn_floats([a, -0.2, 0.0, 0.5, 0.0]),
                Value::Float(0.5),
            ]),
            &void,
            timeout,
            "setAngles",
        )
        .unwrap();
        tls.call(
            tls_get,
            &mb,
            &Value::Tuple(vec![names.clone(), Value::Bool(true)]),
            &floats,
            timeout,
            "getAngles",
        )
        .unwrap();
        if i >= 100 {
            tls_rt.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    drop(tls);
    drop(tls_peer);

    // 1b. The arm's control step.
    let mut arm = NaoArm::connect(NaoConfig::new(&peer.url), Arc::new(WallClock::new())).unwrap();
    arm.set_stiffness(1.0).unwrap();
    let mut step = Vec::with_capacity(iterations);
    for i in 0..iterations + 100 {
        let target = JointAngles([0.05 * ((i % 10) as f64), -0.2, 0.0, 0.5, 0.0]);
        let t0 = Instant::now();
        arm.command(&target).unwrap();
        arm.read().unwrap();
        if i >= 100 {
            step.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }

    println!("\n| measurement (µs)                             |      n |   median |      p90 |      p99 |      max |");
    println!("|----------------------------------------------|--------|----------|----------|----------|----------|");
    row("setAngles + getAngles (session, sequential)", rt);
    row("the same over TLS (Python TLS front end)", tls_rt);
    row("NaoArm command + read (3 calls, read paired)", step);

    // 2. The 100 Hz stream.
    let seconds: f64 = std::env::var("SOFTGRASP_BENCH_STREAM_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let period = Duration::from_millis(10);
    let periods = (seconds / period.as_secs_f64()).round() as usize;
    let policy = softgrasp_nao::realtime::current_policy();
    let start = Instant::now() + period;
    let (mut late, mut errors) = (0usize, 0usize);
    let mut lateness = Vec::with_capacity(periods);
    // When setAngles for period k is on the wire (pipelined: `command` does not wait for the reply),
    // relative to k's due time: what the robot sees.
    let mut sent_late = Vec::with_capacity(periods);
    let mut sent_missed = 0usize;
    let mut cycle = Vec::with_capacity(periods);
    let (mut command_us, mut read_us) = (Vec::with_capacity(periods), Vec::with_capacity(periods));
    for k in 0..periods {
        let due = start + period * k as u32;
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let t0 = Instant::now();
        let l = t0.saturating_duration_since(due);
        if l > Duration::from_millis(5) {
            late += 1;
        }
        lateness.push(l.as_secs_f64() * 1e6);
        let phase = k as f64 * period.as_secs_f64();
        let target = JointAngles([0.3 * (phase * 2.0).sin(), -0.3, 0.0, 0.6, 0.0]);
        let commanded = arm.command(&target);
        let sent = Instant::now().saturating_duration_since(due);
        if sent > Duration::from_millis(5) {
            sent_missed += 1;
        }
        sent_late.push(sent.as_secs_f64() * 1e6);
        command_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let t1 = Instant::now();
        if commanded.and_then(|_| arm.read()).is_err() {
            errors += 1;
        }
        read_us.push(t1.elapsed().as_secs_f64() * 1e6);
        cycle.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    row(
        &format!("100 Hz stream: start lateness ({seconds:.0} s)"),
        lateness.clone(),
    );
    row("100 Hz stream: setAngles sent, after due", sent_late);
    row("100 Hz stream: command (send, take replies)", command_us);
    row("100 Hz stream: read (waits <= read_wait)", read_us);
    row("100 Hz stream: command + read per period", cycle);
    println!(
        "\n100 Hz stream for {seconds:.0} s ({policy}): {periods} periods, {late} started > 5 ms late, \
         {sent_missed} with setAngles sent > 5 ms after the due time, {errors} failed calls, max start \
         lateness {:.2} ms",
        lateness.iter().copied().fold(0.0, f64::max) / 1000.0
    );
}
