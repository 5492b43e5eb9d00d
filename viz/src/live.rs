//! `--foxglove`: a live, read-only Foxglove WebSocket server (the SDK's, protocol `foxglove.sdk.v1`)
//! publishing what a session would hold while the TUI or a headless run works.
//!
//! The engine hands every message to a [`LiveView`] on its own thread; the view only puts it in a
//! bounded queue and drops it when the queue is full, so neither a slow nor a hostile client can slow
//! the control loop. One publisher thread converts (the same [`Converter`] as sessions, JPEG encoding
//! included) and logs to the SDK's channels; the SDK's own tokio runtime (one worker) sends to the
//! subscribed clients, dropping the oldest messages for a client that does not keep up. The server
//! advertises no capability: clients can subscribe, nothing else (no publishing, services or
//! parameters).

use crate::convert::{Converter, VizConfig};
use crate::VizError;
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use serde_json::Value;
use softgrasp_engine::session::record::{log_message, DerivedMessage};
use softgrasp_engine::session::schemas::schema_for;
use softgrasp_engine::session::{to_ns, Recorder};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;

/// The default address: loopback only. Reach it from a laptop with `ssh -L 8765:127.0.0.1:8765 robot-pc`.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages the queue between the engine and the publisher holds (a few seconds of every stream at
/// 100 Hz); beyond it new messages are dropped.
pub const QUEUE: usize = 4096;

#[derive(Debug, Clone)]
pub struct LiveOptions {
    pub addr: SocketAddr,
    /// Bind a non-loopback address: off unless asked (`--foxglove-allow-remote`), since the server has
    /// no authentication and anyone who reaches the port sees the camera.
    pub allow_remote: bool,
    pub config: VizConfig,
    pub queue: usize,
}

impl LiveOptions {
    pub fn new(addr: SocketAddr, allow_remote: bool, config: VizConfig) -> LiveOptions {
        LiveOptions {
            addr,
            allow_remote,
            config,
            queue: QUEUE,
        }
    }
}

enum Item {
    Message {
        stream: String,
        time: f64,
        message: Value,
    },
    Stop,
}

/// What the engine is given ([`softgrasp_engine::Engine::set_live_view`]): a non-blocking queue end.
pub struct LiveView {
    tx: SyncSender<Item>,
    dropped: Arc<AtomicU64>,
}

impl Recorder for LiveView {
    fn record(&mut self, stream: &str, time: f64, message: &Value) {
        let item = Item::Message {
            stream: stream.to_string(),
            time,
            message: message.clone(),
        };
        match self.tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
    fn finish(&mut self) -> Result<(), String> {
        Ok(())
    }
    fn name(&self) -> String {
        "foxglove".into()
    }
}

/// A feed that waits for room in the queue: for replaying a recording into the server, where nothing
/// is a control loop and nothing should be dropped.
pub struct LiveFeed {
    tx: SyncSender<Item>,
}

impl LiveFeed {
    /// False when the server has stopped.
    pub fn send(&self, stream: &str, time: f64, message: Value) -> bool {
        self.tx
            .send(Item::Message {
                stream: stream.to_string(),
                time,
                message,
            })
            .is_ok()
    }
}

pub struct LiveServer {
    tx: SyncSender<Item>,
    dropped: Arc<AtomicU64>,
    addr: SocketAddr,
    thread: Option<std::thread::JoinHandle<()>>,
    handle: Option<WebSocketServerHandle>,
    runtime: Option<tokio::runtime::Runtime>,
}

/// True for an address only this machine reaches.
pub fn is_loopback(addr: &SocketAddr) -> bool {
    addr.ip().is_loopback()
}

impl LiveServer {
    /// Bind and start serving. Refuses a non-loopback address unless `allow_remote`.
    pub fn start(opts: LiveOptions) -> Result<LiveServer, VizError> {
        let err = |reason: String| VizError::Server {
            addr: opts.addr.to_string(),
            reason,
        };
        if !is_loopback(&opts.addr) && !opts.allow_remote {
            return Err(err(
                "not a loopback address: the server has no authentication and shows the camera to anyone \
                 who reaches it; use ssh -L to watch from another machine, or add --foxglove-allow-remote \
                 to bind it anyway"
                    .into(),
            ));
        }
        // One worker: sending to clients is light, and the machine's other core belongs to the engine.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("foxglove-ws")
            .enable_all()
            .build()
            .map_err(|e| err(format!("starting the server's runtime: {e}")))?;
        let ctx = Context::new();
        let handle = ctx
            .websocket_server()
            .name("softgrasp")
            .bind(opts.addr.ip().to_string(), opts.addr.port())
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| err(e.to_string()))?;
        let addr = SocketAddr::new(opts.addr.ip(), handle.port());
        let (tx, rx) = sync_channel(opts.queue.max(1));
        let config = opts.config.clone();
        let thread = std::thread::Builder::new()
            .name("foxglove-publish".into())
            .spawn(move || publish(rx, ctx, config))
            .map_err(|e| err(format!("starting the publisher thread: {e}")))?;
        Ok(LiveServer {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
            addr,
            thread: Some(thread),
            handle: Some(handle),
            runtime: Some(runtime),
        })
    }

    /// The address it listens on (the real port when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn view(&self) -> LiveView {
        LiveView {
            tx: self.tx.clone(),
            dropped: self.dropped.clone(),
        }
    }

    pub fn feed(&self) -> LiveFeed {
        LiveFeed { tx: self.tx.clone() }
    }

    /// Messages the engine's view dropped because the publisher was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Connected clients.
    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        // The publisher ends on Stop (queued behind what is left) or when every sender is gone.
        // A blocking send: the publisher drains the queue, so there is room soon (Err: it is gone).
        let _ = self.tx.send(Item::Stop);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(h) = self.handle.take() {
            let _ = h.stop();
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(std::time::Duration::from_secs(1));
        }
    }
}

/// The publisher thread: convert and log until stopped.
fn publish(rx: Receiver<Item>, ctx: Arc<Context>, config: VizConfig) {
    let mut conv = Converter::new(config);
    let mut channels: HashMap<String, Arc<RawChannel>> = HashMap::new();
    let mut derived: Vec<DerivedMessage> = Vec::new();
    let mut json = Vec::with_capacity(1024);
    let mut warned = false;
    while let Ok(Item::Message {
        stream,
        time,
        message,
    }) = rx.recv()
    {
        let meta = PartialMetadata::with_log_time(to_ns(time));
        // The raw image JSON (900 KiB a frame) goes out as the JPEG the converter makes.
        if stream != "camera" {
            json.clear();
            if serde_json::to_writer(&mut json, &message).is_ok() {
                if let Some(c) = json_channel(&ctx, &mut channels, &stream) {
                    c.log_with_meta(&json, meta);
                }
            }
            if let Some(log) = log_message(time, &message) {
                json.clear();
                if serde_json::to_writer(&mut json, &log).is_ok() {
                    if let Some(c) = json_channel(&ctx, &mut channels, "log") {
                        c.log_with_meta(&json, meta);
                    }
                }
            }
        }
        derived.clear();
        conv.convert(&stream, time, &message, &mut derived);
        for d in &derived {
            if let Some(c) = derived_channel(&ctx, &mut channels, d) {
                c.log_with_meta(&d.data, PartialMetadata::with_log_time(to_ns(d.time)));
            }
        }
        if conv.errors > 0 && !warned {
            warned = true;
            tracing::warn!(error = ?conv.last_error, "foxglove: a message could not be converted");
        }
    }
}

fn json_channel(
    ctx: &Arc<Context>,
    channels: &mut HashMap<String, Arc<RawChannel>>,
    stream: &str,
) -> Option<Arc<RawChannel>> {
    if let Some(c) = channels.get(stream) {
        return Some(c.clone());
    }
    let (name, schema) = schema_for(stream);
    let data = serde_json::to_vec(&schema).ok()?;
    let c = ChannelBuilder::new(stream)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", data))
        .build_raw()
        .map_err(|e| tracing::warn!(stream, error = %e, "foxglove: no channel"))
        .ok()?;
    channels.insert(stream.to_string(), c.clone());
    Some(c)
}

fn derived_channel(
    ctx: &Arc<Context>,
    channels: &mut HashMap<String, Arc<RawChannel>>,
    d: &DerivedMessage,
) -> Option<Arc<RawChannel>> {
    let ch = &d.channel;
    if let Some(c) = channels.get(&ch.topic) {
        return Some(c.clone());
    }
    let c = ChannelBuilder::new(ch.topic.clone())
        .context(ctx)
        .message_encoding(ch.message_encoding.clone())
        .schema(Schema::new(
            ch.schema_name.clone(),
            ch.schema_encoding.clone(),
            ch.schema_data.clone(),
        ))
        .build_raw()
        .map_err(|e| tracing::warn!(topic = %ch.topic, error = %e, "foxglove: no channel"))
        .ok()?;
    channels.insert(ch.topic.clone(), c.clone());
    Some(c)
}
