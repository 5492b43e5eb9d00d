//! The `softgrasp` binary in a real pseudo-terminal (a detached tmux session), driven by keys, with the
//! screen read back through `capture-pane`. Shared by the TUI and tactile end-to-end tests (each includes
//! this file with `#[path]`).
// Each test crate uses only some of these.
#![allow(dead_code)]

use std::process::Command;
use std::time::{Duration, Instant};

/// `tmux -L SOCKET ARGS`: each session runs on its own server, since tests starting sessions in parallel
/// on one not-yet-running default server race its start (one of them fails with "server exited").
fn tmux_on(socket: &str, args: &[&str]) -> std::process::Output {
    Command::new("tmux")
        .arg("-L")
        .arg(socket)
        .args(args)
        .output()
        .expect("tmux must be installed (scripts/install-deps.sh)")
}

pub struct Tmux {
    pub session: String,
    _logs: tempfile::TempDir,
}

impl Tmux {
    /// `softgrasp ARGS` in a new `width` x `height` session named after `name` and this process. The app
    /// logs to a temp folder; `sleep 30` keeps the pane (and what the app left on it) after it exits.
    pub fn start(name: &str, width: u16, height: u16, args: &str) -> Tmux {
        Tmux::start_with_env(name, width, height, "", args)
    }

    /// [`Tmux::start`] with `env` (`NAME=value ...`, shell words) in the app's environment only.
    pub fn start_with_env(name: &str, width: u16, height: u16, env: &str, args: &str) -> Tmux {
        Tmux::launch(name, width, height, "", env, args)
    }

    /// [`Tmux::start`] with everything written to the pane also appended, raw, to `log` (tmux
    /// `pipe-pane`), so a test can look for what was drawn only for a moment. The app starts once the log
    /// is open.
    pub fn start_logged(name: &str, width: u16, height: u16, args: &str, log: &std::path::Path) -> Tmux {
        let log = log.display();
        let wait = format!("while [ ! -e {log} ]; do sleep 0.05; done;");
        let t = Tmux::launch(name, width, height, &wait, "", args);
        let pipe = format!("cat >> {log}");
        assert!(t.tmux(&["pipe-pane", "-t", &t.session, &pipe]).status.success());
        t
    }

    /// `before` (shell commands), then `env softgrasp args`, then the `sleep` that keeps the pane.
    fn launch(name: &str, width: u16, height: u16, before: &str, env: &str, args: &str) -> Tmux {
        let logs = tempfile::tempdir().unwrap();
        let session = format!("sg-{name}-{}", std::process::id());
        let cmd = format!(
            "{before} SOFTGRASP_LOG_DIR={} {env} {} {args}; sleep 30",
            logs.path().display(),
            env!("CARGO_BIN_EXE_softgrasp")
        );
        let out = tmux_on(
            &session,
            &[
                "new-session",
                "-d",
                "-s",
                &session,
                "-x",
                &width.to_string(),
                "-y",
                &height.to_string(),
                &cmd,
            ],
        );
        assert!(
            out.status.success(),
            "tmux new-session: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmux { session, _logs: logs }
    }

    /// One capture of the pane. The app may be halfway through writing a frame (a loaded machine makes
    /// that likely for a big screen): use [`Tmux::settled`] or the waits below before reading details.
    pub fn screen(&self) -> String {
        String::from_utf8_lossy(&self.tmux(&["capture-pane", "-p", "-t", &self.session]).stdout).into_owned()
    }

    /// A tmux command on this session's server.
    pub fn tmux(&self, args: &[&str]) -> std::process::Output {
        tmux_on(&self.session, args)
    }

    /// A capture equal to the one taken 15 ms before it: a whole frame, not one torn by a redraw in
    /// progress. After 3 s of constant change, the last capture.
    pub fn settled(&self) -> String {
        let end = Instant::now() + Duration::from_secs(3);
        let mut last = self.screen();
        loop {
            std::thread::sleep(Duration::from_millis(15));
            let now = self.screen();
            if now == last || Instant::now() >= end {
                return now;
            }
            last = now;
        }
    }

    pub fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", &self.session];
        args.extend_from_slice(keys);
        assert!(self.tmux(&args).status.success());
    }

    /// Type a `:` command line and run it.
    pub fn command(&self, line: &str) {
        self.keys(&[":"]);
        // -l: literal text, so words like `Enter` or `Space` in the line are typed, not pressed.
        assert!(self
            .tmux(&["send-keys", "-t", &self.session, "-l", line])
            .status
            .success());
        self.keys(&["Enter"]);
    }

    /// Wait until a whole frame shows `text`, or fail with what the screen shows.
    pub fn wait_for(&self, text: &str, timeout: Duration) -> String {
        self.wait_for_all(&[text], timeout)
    }

    /// Wait until one whole frame shows every one of `texts`, or fail naming those it lacks.
    pub fn wait_for_all(&self, texts: &[&str], timeout: Duration) -> String {
        self.wait_until(timeout, &format!("{texts:?}"), |s| {
            texts.iter().all(|t| s.contains(t))
        })
    }

    /// Wait until a whole frame satisfies `done` (`what` names the wait in the failure message).
    pub fn wait_until(&self, timeout: Duration, what: &str, done: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            // The cheap capture first; a frame that seems to pass is checked again once settled.
            if done(&self.screen()) {
                let s = self.settled();
                if done(&s) {
                    return s;
                }
            }
            if start.elapsed() > timeout {
                panic!(
                    "screen never showed {what} within {timeout:?}; it shows:\n{}",
                    self.settled()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn resize(&self, w: u16, h: u16) {
        assert!(self
            .tmux(&[
                "resize-window",
                "-t",
                &self.session,
                "-x",
                &w.to_string(),
                "-y",
                &h.to_string()
            ])
            .status
            .success());
    }

    /// Wait until the app has quit (`marker`, text only the app draws, is gone from the pane).
    pub fn wait_gone(&self, marker: &str, timeout: Duration) {
        let start = Instant::now();
        while self.screen().contains(marker) {
            assert!(
                start.elapsed() < timeout,
                "the app did not quit:\n{}",
                self.screen()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.tmux(&["kill-server"]);
    }
}
