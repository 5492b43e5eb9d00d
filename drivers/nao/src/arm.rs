//! NAO's right arm over ALMotion, as an engine [`Arm`].
//!
//! - `command` sends `setAngles(names, angles, fractionMaxSpeed)` once per control period, with the
//!   fraction bounded by [`NaoConfig::speed_fraction`]; the engine's safety decorators (limits, speed,
//!   e-stop) sit in front of this arm, so nothing reaches the robot unchecked.
//! - `read` sends `getAngles(names, true)` (encoders) and `getStiffnesses(names)` together and waits for
//!   both, one round trip.
//! - `set_stiffness` ramps with `stiffnessInterpolation`, never `setStiffnesses`: stiffness never jumps.
//! - The link is watched by a supervisor thread: a dropped connection shows as `Lost` at once (the
//!   reader thread sees the socket close), then `Reconnecting` with exponential backoff until the robot
//!   answers again. While not connected every call fails with [`DeviceError::Disconnected`], so the engine
//!   stops motion. Nothing is queued: a command that could not be sent is gone, and after reconnecting
//!   the robot receives only commands issued after it.
//!
//! Why motion stops on loss: setAngles is fire-and-forget on the robot, which goes on toward the last
//! target it got. The speed decorator limits each target to one period's travel past the previous one,
//! so the arm stops within about one control period of motion after the last command.

use crate::client::{parse_url, ClientError, ConnectOptions, Credentials, Endpoint, MetaObject, Session};
use crate::message::Address;
use crate::signature::Sig;
use crate::value::Value;
use softgrasp_engine::clock::Clock;
use softgrasp_engine::devices::{Arm, ArmState, DeviceError, LinkState};
use softgrasp_engine::joints::{Joint, JointAngles};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The ALMotion methods this driver calls, with the signatures a real robot's metaObject lists.
const SET_ANGLES: (&str, &str, &str) = ("setAngles", "(mmf)", "v");
const GET_ANGLES: (&str, &str, &str) = ("getAngles", "(mb)", "[f]");
const GET_STIFFNESSES: (&str, &str, &str) = ("getStiffnesses", "(m)", "[f]");
const STIFFNESS_INTERPOLATION: (&str, &str, &str) = ("stiffnessInterpolation", "(mmm)", "v");
const WAKE_UP: (&str, &str, &str) = ("wakeUp", "()", "v");
const REST: (&str, &str, &str) = ("rest", "()", "v");
const ROBOT_IS_WAKE_UP: (&str, &str, &str) = ("robotIsWakeUp", "()", "b");

#[derive(Debug, Clone)]
pub struct NaoConfig {
    /// `nao://HOST[:PORT]` or `tcp://HOST:PORT`.
    pub url: String,
    /// Period at which the engine streams targets, seconds (ALMotion runs at 50 Hz before NAOqi 2.8).
    pub control_period: f64,
    /// fractionMaxSpeed sent with every setAngles, clamped to (0, 1].
    pub speed_fraction: f64,
    /// Timeout of one control call (setAngles, getAngles).
    pub call_timeout: Duration,
    /// Seconds a full 0 -> 1 stiffness ramp takes; smaller changes take proportionally less.
    pub stiffness_ramp_seconds: f64,
    pub connect: ConnectOptions,
    /// First wait before reconnecting, doubled after each failed attempt up to `backoff_max`.
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
    /// The service to drive (ALMotion on a robot).
    pub service: String,
}

impl NaoConfig {
    pub fn new(url: &str) -> NaoConfig {
        NaoConfig {
            url: url.to_string(),
            control_period: 0.02,
            speed_fraction: 0.5,
            call_timeout: Duration::from_millis(500),
            stiffness_ramp_seconds: 1.0,
            connect: ConnectOptions::default(),
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            service: "ALMotion".to_string(),
        }
    }

    /// Credentials from SOFTGRASP_NAO_USER / SOFTGRASP_NAO_TOKEN, for robots with login enabled.
    pub fn with_env_credentials(mut self) -> NaoConfig {
        if let (Ok(user), Ok(token)) = (
            std::env::var("SOFTGRASP_NAO_USER"),
            std::env::var("SOFTGRASP_NAO_TOKEN"),
        ) {
            self.connect.credentials = Some(Credentials { user, token });
        }
        self
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NaoError {
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error("{0}")]
    Config(String),
}

/// A connected ALMotion with its method ids resolved.
struct Motion {
    session: Session,
    service: u32,
    set_angles: u32,
    get_angles: u32,
    get_stiffnesses: u32,
    stiffness_interpolation: u32,
    wake_up: u32,
    rest: u32,
    robot_is_wake_up: u32,
}

impl Motion {
    fn connect(endpoint: &Endpoint, config: &NaoConfig) -> Result<Motion, ClientError> {
        let session = Session::connect(endpoint, &config.connect)?;
        let info = session.service(&config.service)?;
        let meta: MetaObject = session.meta_object(info.id, &config.service)?;
        let id = |m: (&str, &str, &str)| meta.method(&config.service, m.0, m.1, m.2);
        Ok(Motion {
            set_angles: id(SET_ANGLES)?,
            get_angles: id(GET_ANGLES)?,
            get_stiffnesses: id(GET_STIFFNESSES)?,
            stiffness_interpolation: id(STIFFNESS_INTERPOLATION)?,
            wake_up: id(WAKE_UP)?,
            rest: id(REST)?,
            robot_is_wake_up: id(ROBOT_IS_WAKE_UP)?,
            service: info.id,
            session,
        })
    }

    fn address(&self, action: u32) -> Address {
        Address {
            service: self.service,
            object: 1,
            action,
        }
    }
}

struct LinkInner {
    state: LinkState,
    motion: Option<Arc<Motion>>,
    last_error: String,
    shutdown: bool,
    consecutive_timeouts: u32,
}

struct Link {
    inner: Mutex<LinkInner>,
    changed: Condvar,
}

fn lock(m: &Mutex<LinkInner>) -> MutexGuard<'_, LinkInner> {
    // The guarded data is plain state; a panicked holder leaves it consistent enough to go on.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// After this many timeouts in a row the robot is taken as gone (a link can die without a FIN).
const TIMEOUTS_BEFORE_LOSS: u32 = 3;

impl Link {
    /// Mark `motion` lost, unless a newer connection already replaced it.
    fn lose(&self, motion: &Arc<Motion>, reason: String) {
        let mut g = lock(&self.inner);
        if g.motion.as_ref().is_some_and(|m| Arc::ptr_eq(m, motion)) {
            g.motion = None;
            g.state = LinkState::Lost;
            g.last_error = reason;
            self.changed.notify_all();
        }
    }
}

/// NAO's right arm over ALMotion.
pub struct NaoArm {
    config: NaoConfig,
    describe: String,
    link: Arc<Link>,
    supervisor: Option<JoinHandle<()>>,
    clock: Arc<dyn Clock>,
    last_command: Option<JointAngles>,
    names: Value,
}

fn joint_names() -> Value {
    Value::dyn_strings(Joint::ALL.iter().map(|j| j.name()))
}

impl NaoArm {
    /// Connect (blocking), look ALMotion up and check its method signatures. The errors say what is
    /// wrong: the URL, the host, a refused connection, a missing service or a mismatched method.
    pub fn connect(config: NaoConfig, clock: Arc<dyn Clock>) -> Result<NaoArm, NaoError> {
        let endpoint = parse_url(&config.url)?;
        if !(config.control_period > 0.0 && config.control_period.is_finite()) {
            return Err(NaoError::Config(format!(
                "control period {} s must be a positive number",
                config.control_period
            )));
        }
        let mut config = config;
        config.speed_fraction = if config.speed_fraction.is_finite() {
            config.speed_fraction.clamp(0.01, 1.0)
        } else {
            0.5
        };
        let motion = Motion::connect(&endpoint, &config)?;
        adopt_issued_token(&mut config, &motion);
        let link = Arc::new(Link {
            inner: Mutex::new(LinkInner {
                state: LinkState::Connected,
                motion: Some(Arc::new(motion)),
                last_error: String::new(),
                shutdown: false,
                consecutive_timeouts: 0,
            }),
            changed: Condvar::new(),
        });
        let describe = format!(
            "{}://{}",
            if endpoint.tls { "nao+tls" } else { "nao" },
            endpoint.to_string().split("://").nth(1).unwrap_or_default()
        );
        let sup_link = link.clone();
        let sup_config = config.clone();
        let supervisor = std::thread::Builder::new()
            .name("nao-link".into())
            .spawn(move || supervise(sup_link, endpoint, sup_config))
            .map_err(|e| NaoError::Config(format!("cannot start the link supervisor thread: {e}")))?;
        Ok(NaoArm {
            describe,
            config,
            link,
            supervisor: Some(supervisor),
            clock,
            last_command: None,
            names: joint_names(),
        })
    }

    fn device_error(&self, e: ClientError) -> DeviceError {
        let device = self.describe.clone();
        match e {
            ClientError::Timeout { after_ms, .. } => DeviceError::Timeout { device, after_ms },
            ClientError::Disconnected { reason, .. } => DeviceError::Disconnected { device, reason },
            ClientError::Remote { what, message } => DeviceError::Refused {
                device,
                reason: format!("{what}: {message}"),
            },
            ClientError::BadReply { what, reason } => DeviceError::BadData {
                device,
                reason: format!("{what}: {reason}"),
            },
            other => DeviceError::Failed {
                device,
                reason: other.to_string(),
            },
        }
    }

    /// The current connection, or the Disconnected error that says why there is none.
    fn motion(&self) -> Result<Arc<Motion>, DeviceError> {
        let g = lock(&self.link.inner);
        match &g.motion {
            Some(m) => Ok(m.clone()),
            None => Err(DeviceError::Disconnected {
                device: self.describe.clone(),
                reason: format!(
                    "{} ({})",
                    g.last_error,
                    match g.state {
                        LinkState::Reconnecting => "reconnecting",
                        LinkState::Connecting => "connecting",
                        _ => "link lost",
                    }
                ),
            }),
        }
    }

    /// Book-keeping after each call: a disconnect or repeated timeouts mark the link lost.
    fn settle<T>(&mut self, motion: &Arc<Motion>, r: Result<T, ClientError>) -> Result<T, DeviceError> {
        match r {
            Ok(v) => {
                lock(&self.link.inner).consecutive_timeouts = 0;
                Ok(v)
            }
            Err(e) => {
                if e.is_disconnect() {
                    self.link.lose(motion, e.to_string());
                } else if matches!(e, ClientError::Timeout { .. }) {
                    let n = {
                        let mut g = lock(&self.link.inner);
                        g.consecutive_timeouts += 1;
                        g.consecutive_timeouts
                    };
                    if n >= TIMEOUTS_BEFORE_LOSS {
                        self.link.lose(motion, format!("{n} calls in a row timed out"));
                    }
                }
                // The next command must not assume the robot got this one.
                self.last_command = None;
                Err(self.device_error(e))
            }
        }
    }

    fn call(
        &mut self,
        action: fn(&Motion) -> u32,
        params: &str,
        returns: &str,
        args: Value,
        timeout: Duration,
        what: &str,
    ) -> Result<Value, DeviceError> {
        let motion = self.motion()?;
        let sig = |s: &str| Sig::parse(s).unwrap_or(Sig::Dynamic);
        let r = motion.session.call(
            motion.address(action(&motion)),
            &sig(params),
            &args,
            &sig(returns),
            timeout,
            what,
        );
        self.settle(&motion, r)
    }

    /// ALMotion.wakeUp(): stiffness on and the robot to its standing posture. Blocks until done.
    pub fn wake_up(&mut self) -> Result<(), DeviceError> {
        self.last_command = None;
        let t = self.config.call_timeout + Duration::from_secs(10);
        self.call(
            |m| m.wake_up,
            WAKE_UP.1,
            WAKE_UP.2,
            Value::Tuple(vec![]),
            t,
            "ALMotion.wakeUp",
        )
        .map(|_| ())
    }

    /// ALMotion.rest(): the robot to its rest posture, then stiffness off. Blocks until done.
    pub fn rest(&mut self) -> Result<(), DeviceError> {
        self.last_command = None;
        let t = self.config.call_timeout + Duration::from_secs(10);
        self.call(
            |m| m.rest,
            REST.1,
            REST.2,
            Value::Tuple(vec![]),
            t,
            "ALMotion.rest",
        )
        .map(|_| ())
    }

    pub fn robot_is_wake_up(&mut self) -> Result<bool, DeviceError> {
        let t = self.config.call_timeout;
        let v = self.call(
            |m| m.robot_is_wake_up,
            ROBOT_IS_WAKE_UP.1,
            ROBOT_IS_WAKE_UP.2,
            Value::Tuple(vec![]),
            t,
            "ALMotion.robotIsWakeUp",
        )?;
        v.as_bool().ok_or_else(|| DeviceError::BadData {
            device: self.describe.clone(),
            reason: format!("robotIsWakeUp returned {v:?}"),
        })
    }

    /// The last connection error, for the status line.
    pub fn last_error(&self) -> String {
        lock(&self.link.inner).last_error.clone()
    }

    fn five(&self, v: &Value, what: &str) -> Result<[f64; 5], DeviceError> {
        let bad = |reason: String| DeviceError::BadData {
            device: self.describe.clone(),
            reason: format!("{what}: {reason}"),
        };
        let list = v
            .as_list()
            .ok_or_else(|| bad(format!("expected a list, got {v:?}")))?;
        if list.len() != 5 {
            return Err(bad(format!("expected 5 values, got {}", list.len())));
        }
        let mut out = [0.0; 5];
        for (o, x) in out.iter_mut().zip(list) {
            *o = x
                .as_f64()
                .filter(|f| f.is_finite())
                .ok_or_else(|| bad(format!("{x:?} is not a finite number")))?;
        }
        Ok(out)
    }
}

impl Arm for NaoArm {
    fn read(&mut self) -> Result<ArmState, DeviceError> {
        let motion = self.motion()?;
        let floats = Sig::List(Box::new(Sig::Float));
        let t = self.config.call_timeout;
        // Both calls in flight at once: one round trip.
        let both = (|| {
            let angles = motion.session.start(
                motion.address(motion.get_angles),
                &Sig::Tuple(vec![Sig::Dynamic, Sig::Bool], None),
                &Value::Tuple(vec![self.names.clone(), Value::Bool(true)]),
                "ALMotion.getAngles",
            )?;
            let stiff = motion.session.start(
                motion.address(motion.get_stiffnesses),
                &Sig::Tuple(vec![Sig::Dynamic], None),
                &Value::Tuple(vec![self.names.clone()]),
                "ALMotion.getStiffnesses",
            )?;
            let a = angles.value(&floats, t);
            let s = stiff.value(&floats, t);
            Ok::<_, ClientError>((a?, s?))
        })();
        let time = self.clock.now();
        let (angles, stiffness) = self.settle(&motion, both)?;
        let measured = JointAngles(self.five(&angles, "getAngles")?);
        let stiffness = self.five(&stiffness, "getStiffnesses")?;
        Ok(ArmState {
            time,
            measured,
            commanded: self.last_command.unwrap_or(measured),
            // The weakest joint: what the arm can be trusted to hold.
            stiffness: stiffness.iter().copied().fold(f64::INFINITY, f64::min),
        })
    }

    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        if target.0.iter().any(|a| !a.is_finite()) {
            return Err(DeviceError::Refused {
                device: self.describe.clone(),
                reason: format!("non-finite target {target:?}"),
            });
        }
        let args = Value::Tuple(vec![
            self.names.clone(),
            Value::dyn_floats(target.0.iter().map(|&a| a as f32)),
            Value::Float(self.config.speed_fraction as f32),
        ]);
        let t = self.config.call_timeout;
        self.call(
            |m| m.set_angles,
            SET_ANGLES.1,
            SET_ANGLES.2,
            args,
            t,
            "ALMotion.setAngles",
        )?;
        self.last_command = Some(*target);
        Ok(())
    }

    fn set_stiffness(&mut self, stiffness: f64) -> Result<(), DeviceError> {
        if !(0.0..=1.0).contains(&stiffness) {
            return Err(DeviceError::Refused {
                device: self.describe.clone(),
                reason: format!("stiffness {stiffness} is outside 0..1"),
            });
        }
        let now = self.read()?.stiffness;
        let change = (stiffness - now).abs();
        if change < 1e-3 {
            return Ok(());
        }
        // A ramp, never a jump: the full range takes `stiffness_ramp_seconds`, at least 0.1 s.
        let seconds = (change * self.config.stiffness_ramp_seconds).max(0.1);
        let args = Value::Tuple(vec![
            self.names.clone(),
            Value::Dynamic(Sig::Float, Box::new(Value::Float(stiffness as f32))),
            Value::Dynamic(Sig::Float, Box::new(Value::Float(seconds as f32))),
        ]);
        // stiffnessInterpolation blocks on the robot for the ramp's duration.
        let t = self.config.call_timeout + Duration::from_secs_f64(seconds);
        self.call(
            |m| m.stiffness_interpolation,
            STIFFNESS_INTERPOLATION.1,
            STIFFNESS_INTERPOLATION.2,
            args,
            t,
            "ALMotion.stiffnessInterpolation",
        )
        .map(|_| ())
    }

    fn control_period(&self) -> f64 {
        self.config.control_period
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn link(&self) -> LinkState {
        lock(&self.link.inner).state
    }
}

impl Drop for NaoArm {
    fn drop(&mut self) {
        {
            let mut g = lock(&self.link.inner);
            g.shutdown = true;
            self.link.changed.notify_all();
        }
        if let Some(s) = self.supervisor.take() {
            let _ = s.join();
        }
    }
}

/// A robot that rotated the token at login accepts only the new one from then on (reconnects too).
fn adopt_issued_token(config: &mut NaoConfig, motion: &Motion) {
    if let (Some(token), Some(c)) = (motion.session.issued_token(), config.connect.credentials.as_mut()) {
        c.token = token.to_string();
    }
}

/// How often a connected link is checked for a dropped socket when no call notices it.
const WATCH_INTERVAL: Duration = Duration::from_millis(50);

/// Watch the link; when it is lost, reconnect with exponential backoff. Never sends any motion
/// command: after reconnecting, the robot hears only what the engine sends next.
fn supervise(link: Arc<Link>, endpoint: Endpoint, mut config: NaoConfig) {
    let mut backoff = config.backoff_initial;
    loop {
        // Wait while connected (checking the socket), or for the backoff while lost.
        {
            let mut g = lock(&link.inner);
            loop {
                if g.shutdown {
                    return;
                }
                match &g.motion {
                    Some(m) => {
                        if let Some(reason) = (!m.session.is_alive()).then(|| m.session.loss_reason()) {
                            g.motion = None;
                            g.state = LinkState::Lost;
                            g.last_error = reason.unwrap_or_else(|| "connection closed".into());
                            tracing::warn!(error = %g.last_error, "NAO link lost");
                            continue;
                        }
                        backoff = config.backoff_initial;
                        g = link
                            .changed
                            .wait_timeout(g, WATCH_INTERVAL)
                            .map(|(g, _)| g)
                            .unwrap_or_else(|p| p.into_inner().0);
                    }
                    None => {
                        let until = Instant::now() + backoff;
                        while !g.shutdown && Instant::now() < until {
                            let left = until.saturating_duration_since(Instant::now());
                            g = link
                                .changed
                                .wait_timeout(g, left)
                                .map(|(g, _)| g)
                                .unwrap_or_else(|p| p.into_inner().0);
                        }
                        if g.shutdown {
                            return;
                        }
                        g.state = LinkState::Reconnecting;
                        break;
                    }
                }
            }
        }
        // Connect outside the lock: the arm's calls fail fast with Disconnected meanwhile.
        match Motion::connect(&endpoint, &config) {
            Ok(m) => {
                adopt_issued_token(&mut config, &m);
                let mut g = lock(&link.inner);
                if g.shutdown {
                    return;
                }
                g.motion = Some(Arc::new(m));
                g.state = LinkState::Connected;
                g.consecutive_timeouts = 0;
                tracing::info!(%endpoint, "NAO link back");
                link.changed.notify_all();
            }
            Err(e) => {
                let mut g = lock(&link.inner);
                g.last_error = e.to_string();
                tracing::debug!(error = %e, ?backoff, "NAO reconnect failed");
                backoff = (backoff * 2).min(config.backoff_max);
            }
        }
    }
}
