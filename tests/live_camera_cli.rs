//! A live camera end to end through the real binary: the simulator's rendered scene served as an MJPEG
//! stream and read back through OpenCV like a network camera (`--camera sim-stream`, and
//! `--sim-stream-listen` + `--camera http://...`), babbling and reaching on it, and a stream that dies
//! mid-babble (a relay in between is cut) pausing the babble, which goes on when the stream is back.

use softgrasp_engine::joints::JointAngles;
use softgrasp_eval::{hand_cube_at, sim_engine};
use softgrasp_sim::SimConfig;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Output, Stdio};
use std::time::Duration;

mod common;
use common::{bin, copy_dir, fixture, free_port, python, text};

fn events(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

fn of<'a>(events: &'a [serde_json::Value], kind: &str) -> Vec<&'a serde_json::Value> {
    events.iter().filter(|e| e["event"] == kind).collect()
}

fn shipped_models() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sessions/grasp")
}

#[test]
fn babble_and_reach_through_the_simulators_live_stream() {
    let dir = tempfile::tempdir().expect("tempdir");
    let models = dir.path().join("models");
    copy_dir(&shipped_models(), &models);
    let (_engine, handle) = sim_engine(&SimConfig::default(), 1);
    let target = hand_cube_at(&handle, &JointAngles([0.3, -0.4, 0.9, 0.8, 0.0]));
    let t: Vec<String> = target
        .position
        .iter()
        .chain(&target.rotvec)
        .map(|v| format!("{v:.6}"))
        .collect();
    let script = format!(
        "load {m}\nexpect devices.camera_status.live == true\nstiffness 1\nremove 1\n\
         babble ik samples=15 seed=9\nexpect last.kept == 15\nreach pose={t} refine=true\n\
         expect devices.camera_status.link == connected\n",
        m = models.display(),
        t = t.join(",")
    );
    let path = dir.path().join("live.txt");
    std::fs::write(&path, script).expect("script");
    let o = bin()
        .args(["--camera", "sim-stream", "--sim-speed", "4", "run"])
        .arg(&path)
        .arg("--json")
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", text(&o));
    let ev = events(&o);
    let reach = of(&ev, "job_finished")
        .into_iter()
        .rev()
        .find(|e| e["job"] == "reach")
        .unwrap_or_else(|| panic!("no reach: {}", text(&o)));
    let q: Vec<f64> = reach["detail"]["measured"]
        .as_array()
        .expect("measured")
        .iter()
        .map(|v| v.as_f64().expect("angle"))
        .collect();
    let truth = hand_cube_at(&handle, &JointAngles(q.try_into().expect("five joints")));
    let reached_cm = truth.distance_to(&target) * 100.0;
    println!(
        "sim-stream reach: true error {reached_cm:.2} cm, camera saw {}",
        reach["detail"]["error_cm"]
    );
    assert!(
        reached_cm < 1.5,
        "the hand ended {reached_cm:.2} cm from the target"
    );
}

#[test]
fn a_stream_that_dies_mid_babble_pauses_it_and_it_resumes_when_the_stream_is_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intrinsics = dir.path().join("sim.yml");
    let o = bin()
        .args(["sim", "intrinsics", "--out"])
        .arg(&intrinsics)
        .output()
        .expect("sim intrinsics");
    assert!(o.status.success(), "{}", text(&o));
    let served = free_port();
    let mut relay = std::process::Command::new(python())
        .arg(fixture("tcp_relay.py"))
        .args(["--to", &format!("127.0.0.1:{served}")])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("tcp_relay.py");
    let mut relay_out = BufReader::new(relay.stdout.take().expect("stdout"));
    let mut line = String::new();
    relay_out.read_line(&mut line).expect("relay output");
    let port: u16 = line
        .strip_prefix("READY ")
        .and_then(|p| p.trim().parse().ok())
        .expect("relay port");
    let url = format!("http://127.0.0.1:{port}/stream.mjpg");
    let models = dir.path().join("models");
    copy_dir(&shipped_models(), &models);
    let script = format!(
        "load {}\nstiffness 1\nremove 1\nbabble ik samples=40 seed=4\n",
        models.display()
    );
    let path = dir.path().join("babble.txt");
    std::fs::write(&path, script).expect("script");
    let child = bin()
        .args([
            "--sim-stream-listen",
            &format!("127.0.0.1:{served}"),
            "--camera",
            &url,
        ])
        .arg("--intrinsics")
        .arg(&intrinsics)
        .args(["--sim-speed", "4", "run"])
        .arg(&path)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("softgrasp");
    // Mid-babble (40 samples take some 15 s at 4x), the network goes for 3 s.
    std::thread::sleep(Duration::from_secs(6));
    let mut stdin = relay.stdin.take().expect("stdin");
    writeln!(stdin, "cut 3").expect("cut");
    let o = child.wait_with_output().expect("softgrasp ends");
    let _ = relay.kill();
    let _ = relay.wait();
    assert!(o.status.success(), "the babble survives the outage: {}", text(&o));
    let ev = events(&o);
    let paused = of(&ev, "job_paused");
    assert_eq!(paused.len(), 1, "{}", text(&o));
    let why = paused[0]["reason"].as_str().expect("reason");
    assert!(why.contains(&url), "the pause names the camera: {why}");
    let (t0, t1) = (
        paused[0]["time"].as_f64().unwrap(),
        of(&ev, "job_resumed")[0]["time"].as_f64().unwrap(),
    );
    // 3 s of wall time at 4x is 12 s of clock time, and reconnecting takes some more.
    let faults: Vec<String> = of(&ev, "device_fault").iter().map(|e| e.to_string()).collect();
    assert!(
        t1 - t0 >= 10.0,
        "paused {t0:.1} .. {t1:.1} s of clock time: {faults:#?}"
    );
    let samples = of(&ev, "babble_sample");
    let idx: Vec<u64> = samples.iter().map(|s| s["index"].as_u64().unwrap()).collect();
    let first = idx[0];
    assert_eq!(
        idx,
        (first..first + 40).collect::<Vec<_>>(),
        "no sample lost or taken twice"
    );
    assert!(
        samples.iter().any(|s| s["time"].as_f64().unwrap() < t0),
        "some before the cut"
    );
    for s in &samples {
        let t = s["time"].as_f64().unwrap();
        assert!(
            !(t0..t1).contains(&t),
            "a sample at {t:.2} s while the stream was down"
        );
    }
    let done = of(&ev, "job_finished")
        .into_iter()
        .find(|e| e["job"] == "babble ik")
        .expect("babble done");
    assert_eq!(done["detail"]["kept"], 40);
}
