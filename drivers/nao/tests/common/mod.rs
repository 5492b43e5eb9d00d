//! The real libqi peer (tests/nao_peer/peer.py, PyPI `qi`) as a child process, for tests and benches.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

#[allow(unused_imports)] // the tests and the bench each use some of them
pub use softgrasp_testkit::{free_port, python, workspace_root};

pub fn peer_script() -> PathBuf {
    workspace_root().join("tests/nao_peer/peer.py")
}

pub struct Peer {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    pub url: String,
    pub port: u16,
}

impl Peer {
    pub fn start() -> Peer {
        Peer::start_with(0, &[])
    }

    /// Start the peer on `port` (0: any free port) with extra peer.py arguments.
    pub fn start_with(port: u16, args: &[&str]) -> Peer {
        let mut child = Command::new(python())
            .arg(peer_script())
            .arg("--port")
            .arg(port.to_string())
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("cannot start the peer");
        let stdin = child.stdin.take().expect("stdin");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
        let line = read_prefixed(&mut stdout, "READY ").unwrap_or_else(|| {
            let status = child.wait().ok();
            panic!(
                "the libqi peer did not start (exit {status:?}); is `qi` installed in the venv \
                 (`.venv/bin/pip install qi`)?"
            )
        });
        let endpoint = line.trim().to_string();
        let port = endpoint
            .rsplit(':')
            .next()
            .and_then(|p| p.parse().ok())
            .expect("port in READY line");
        let scheme = if endpoint.starts_with("tcps://") {
            "tcps"
        } else {
            "nao"
        };
        Peer {
            child,
            stdin,
            stdout,
            url: format!("{scheme}://127.0.0.1:{port}"),
            port,
        }
    }

    /// Send one control request, return its answer.
    pub fn control(&mut self, req: serde_json::Value) -> serde_json::Value {
        writeln!(self.stdin, "{req}").expect("write to peer");
        self.stdin.flush().expect("flush peer");
        let line = read_prefixed(&mut self.stdout, "CTRL ").expect("peer answered nothing");
        let v: serde_json::Value = serde_json::from_str(&line).expect("peer answer is JSON");
        assert_eq!(v["ok"], true, "peer refused {req}: {v}");
        v
    }

    /// Calls received, as [time, method, args].
    pub fn log(&mut self) -> Vec<serde_json::Value> {
        self.control(serde_json::json!({"op": "log"}))["log"]
            .as_array()
            .cloned()
            .unwrap_or_default()
    }

    pub fn calls_of(&mut self, method: &str) -> Vec<serde_json::Value> {
        self.log().into_iter().filter(|e| e[1] == method).collect()
    }

    pub fn state(&mut self) -> serde_json::Value {
        self.control(serde_json::json!({"op": "state"}))
    }

    /// SIGKILL: the robot vanishes without saying goodbye.
    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The next line starting with `prefix`, without it (libqi logs to stdout too: skip its lines).
fn read_prefixed(r: &mut impl BufRead, prefix: &str) -> Option<String> {
    let mut line = String::new();
    loop {
        line.clear();
        if r.read_line(&mut line).ok()? == 0 {
            return None;
        }
        if let Some(rest) = line.strip_prefix(prefix) {
            return Some(rest.trim_end().to_string());
        }
    }
}

/// The test-only TLS certificates of tests/nao_peer/tls: (certificate, key) paths of `name`.
pub fn tls_files(name: &str) -> (PathBuf, PathBuf) {
    let dir = workspace_root().join("tests/nao_peer/tls");
    (dir.join(format!("{name}.pem")), dir.join(format!("{name}.key")))
}

/// The peer behind TLS with the `robot` test certificate.
pub fn start_tls(port: u16, extra: &[&str]) -> Peer {
    let (cert, key) = tls_files("robot");
    let (cert, key) = (cert.display().to_string(), key.display().to_string());
    let mut args = vec!["--tls-cert", cert.as_str(), "--tls-key", key.as_str()];
    args.extend_from_slice(extra);
    Peer::start_with(port, &args)
}
