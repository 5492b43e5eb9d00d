//! A live MJPEG-over-HTTP camera server: frames drawn by a producer at a fixed rate in wall time,
//! whether or not anybody reads, served as `multipart/x-mixed-replace` at `http://ADDR/stream.mjpg`,
//! the way a network camera (or mjpg-streamer in front of a webcam) serves them. Each client gets
//! every frame in order on its own thread, which blocks while the socket is full, so a reader that
//! stops reading finds frames queued in the TCP buffers, as with a real camera server.
//!
//! softgrasp serves the simulator's rendered scene this way (`--camera sim-stream`,
//! `--sim-stream-listen`), so the whole live path (HTTP, FFmpeg, the capture thread, the stamps)
//! runs against the simulated world.

use crate::error::{CameraError, CvContext, Result};
use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Draws the next frame (BGR).
pub type Producer = Box<dyn FnMut() -> std::result::Result<Mat, String> + Send>;

const BOUNDARY: &str = "softgraspframe";
/// JPEG quality of the served frames (a webcam's MJPG is about this).
const JPEG_QUALITY: i32 = 90;

struct Shared {
    /// The newest encoded frame and its number.
    frame: Mutex<(u64, Arc<Vec<u8>>)>,
    fresh: Condvar,
    stop: AtomicBool,
}

/// A running server; dropping it stops it.
pub struct MjpegServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
}

impl MjpegServer {
    /// Listen on `listen` (`HOST:PORT`; port 0 takes a free one) and serve what `produce` draws, `fps`
    /// frames a second.
    pub fn start(listen: &str, fps: f64, mut produce: Producer) -> Result<MjpegServer> {
        if !(fps.is_finite() && fps > 0.0 && fps <= 240.0) {
            return Err(CameraError::Source {
                source_name: format!("stream {listen}"),
                reason: format!("frame rate {fps} is not between 0 and 240 fps"),
            });
        }
        let listener = TcpListener::bind(listen).map_err(|e| CameraError::Source {
            source_name: format!("stream {listen}"),
            reason: format!("cannot listen: {e}"),
        })?;
        let addr = listener.local_addr().map_err(|e| CameraError::Source {
            source_name: format!("stream {listen}"),
            reason: format!("no local address: {e}"),
        })?;
        let shared = Arc::new(Shared {
            frame: Mutex::new((0, Arc::new(Vec::new()))),
            fresh: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        // The first frame before anybody can connect: a client never waits on an empty stream.
        let first = encode(&produce().map_err(|reason| CameraError::Source {
            source_name: format!("stream {addr}"),
            reason,
        })?)?;
        *shared.frame.lock().unwrap_or_else(|p| p.into_inner()) = (1, Arc::new(first));
        let period = Duration::from_secs_f64(1.0 / fps);
        let producer_shared = shared.clone();
        spawn("mjpeg producer", move || {
            let start = Instant::now();
            let mut n: u32 = 1;
            while !producer_shared.stop.load(Ordering::SeqCst) {
                let due = start + period * n;
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                n = n.saturating_add(1);
                let jpeg = match produce().and_then(|m| encode(&m).map_err(|e| e.to_string())) {
                    Ok(j) => j,
                    Err(e) => {
                        tracing::warn!(error = %e, "stream frame not drawn");
                        continue;
                    }
                };
                let mut f = producer_shared.frame.lock().unwrap_or_else(|p| p.into_inner());
                *f = (f.0 + 1, Arc::new(jpeg));
                drop(f);
                producer_shared.fresh.notify_all();
            }
        })?;
        let accept_shared = shared.clone();
        spawn("mjpeg accept", move || {
            for conn in listener.incoming() {
                if accept_shared.stop.load(Ordering::SeqCst) {
                    return;
                }
                let Ok(conn) = conn else { continue };
                let client_shared = accept_shared.clone();
                let _ = spawn("mjpeg client", move || serve(conn, &client_shared));
            }
        })?;
        Ok(MjpegServer { addr, shared })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The stream's URL, for `--camera`.
    pub fn url(&self) -> String {
        format!("http://{}/stream.mjpg", self.addr)
    }
}

impl Drop for MjpegServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.fresh.notify_all();
        // Wake the accept loop so it sees the stop.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_millis(200));
    }
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> Result<()> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map(|_| ())
        .map_err(|e| CameraError::Source {
            source_name: name.into(),
            reason: format!("no thread: {e}"),
        })
}

fn encode(image: &Mat) -> Result<Vec<u8>> {
    let mut buf = Vector::<u8>::new();
    let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, JPEG_QUALITY]);
    imgcodecs::imencode(".jpg", image, &mut buf, &params).cv("JPEG encoding of a stream frame")?;
    Ok(buf.to_vec())
}

/// One client: read its request, then stream every frame until it goes away or the server stops.
fn serve(conn: TcpStream, shared: &Shared) {
    let _ = conn.set_read_timeout(Some(Duration::from_secs(2)));
    let mut reader = BufReader::new(match conn.try_clone() {
        Ok(c) => c,
        Err(_) => return,
    });
    let mut request = String::new();
    if reader.read_line(&mut request).is_err() {
        return;
    }
    // The headers up to the blank line.
    loop {
        let mut line = String::new();
        match reader.read_line(&mut line) {
            Ok(0) | Err(_) => return,
            Ok(_) if line == "\r\n" || line == "\n" => break,
            Ok(_) => {}
        }
    }
    let mut conn = conn;
    let path = request.split_whitespace().nth(1).unwrap_or("");
    if !(request.starts_with("GET ") && (path == "/stream.mjpg" || path == "/")) {
        let _ = conn.write_all(b"HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n");
        return;
    }
    let header = format!(
        "HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n\
         Cache-Control: no-cache\r\n\r\n"
    );
    if conn.write_all(header.as_bytes()).is_err() {
        return;
    }
    let mut sent = 0;
    loop {
        let jpeg = {
            let mut f = shared.frame.lock().unwrap_or_else(|p| p.into_inner());
            while f.0 == sent && !shared.stop.load(Ordering::SeqCst) {
                f = shared
                    .fresh
                    .wait_timeout(f, Duration::from_secs(1))
                    .unwrap_or_else(|p| p.into_inner())
                    .0;
            }
            if shared.stop.load(Ordering::SeqCst) {
                return;
            }
            sent = f.0;
            f.1.clone()
        };
        let part = format!(
            "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
            jpeg.len()
        );
        let ok = conn.write_all(part.as_bytes()).is_ok()
            && conn.write_all(&jpeg).is_ok()
            && conn.write_all(b"\r\n").is_ok();
        if !ok {
            return;
        }
    }
}
