//! A live MJPEG camera for the capture tests: tests/fixtures/mjpeg_server.py (a real HTTP server that
//! keeps producing frames at its rate whether or not anybody reads, each frame's capture counter drawn
//! in its pixels and its capture time logged on CLOCK_MONOTONIC) as a child process.
// The tests and the capture_age example each use some of it.
#![allow(dead_code)]

use opencv::core::{Mat, Vec3b};
use opencv::prelude::*;
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};

/// CLOCK_MONOTONIC now, seconds: the clock the server stamps frames with, and the one Rust's Instant
/// (and so softgrasp's WallClock) reads on Linux.
pub fn monotonic() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed `ts`.
    let r = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    assert_eq!(r, 0, "clock_gettime");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

pub struct MjpegServer {
    child: Child,
    pub url: String,
    pub port: u16,
}

impl MjpegServer {
    /// Start the server at `fps` frames a second, 640x480.
    pub fn start(fps: f64) -> MjpegServer {
        let script = softgrasp_testkit::fixture("mjpeg_server.py");
        let mut child = Command::new(softgrasp_testkit::python())
            .arg(script)
            .arg("--fps")
            .arg(fps.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("cannot start tests/fixtures/mjpeg_server.py");
        let mut out = BufReader::new(child.stdout.take().expect("stdout"));
        let mut line = String::new();
        out.read_line(&mut line).expect("server output");
        let url = line
            .strip_prefix("READY ")
            .unwrap_or_else(|| panic!("mjpeg_server.py did not start: {line:?}"))
            .trim()
            .to_string();
        let port = url
            .split(':')
            .nth(2)
            .and_then(|p| p.split('/').next())
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no port in {url}"));
        MjpegServer { child, url, port }
    }

    fn get(&self, path: &str) -> String {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", self.port)).expect("connect to the server");
        write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").expect("request");
        let mut body = String::new();
        s.read_to_string(&mut body).expect("reply");
        body.split("\r\n\r\n").nth(1).unwrap_or("").to_string()
    }

    /// Capture time (CLOCK_MONOTONIC, s) of every frame from counter `since` on.
    pub fn captures_since(&self, since: u64) -> std::collections::BTreeMap<u64, f64> {
        let v: serde_json::Value =
            serde_json::from_str(&self.get(&format!("/log?since={since}"))).expect("log JSON");
        v["frames"]
            .as_array()
            .expect("frames")
            .iter()
            .map(|f| (f[0].as_u64().expect("counter"), f[1].as_f64().expect("time")))
            .collect()
    }

    /// Close every stream and refuse new ones for `seconds`.
    pub fn cut(&self, seconds: f64) {
        self.get(&format!("/cut?seconds={seconds}"));
    }
}

impl Drop for MjpegServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The capture counter a frame of mjpeg_server.py carries: 24 blocks of 20x20 px across the top,
/// between a white start block and a black end block. None when the row is not there.
pub fn frame_counter(image: &Mat) -> Option<u64> {
    const BLOCK: i32 = 20;
    let level = |i: i32| -> Option<f64> {
        let x0 = BLOCK * (i + 1);
        let mut sum = 0.0;
        let mut n = 0.0;
        for y in 5..BLOCK - 5 {
            for x in x0 + 5..x0 + BLOCK - 5 {
                let p = image.at_2d::<Vec3b>(y, x).ok()?;
                sum += (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0;
                n += 1.0;
            }
        }
        Some(sum / n)
    };
    if level(0)? < 200.0 || level(25)? > 55.0 {
        return None;
    }
    let mut n = 0u64;
    for i in 1..=24 {
        n = n * 2 + u64::from(level(i)? > 128.0);
    }
    Some(n)
}
