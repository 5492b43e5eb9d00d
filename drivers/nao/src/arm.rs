//! NAO's right arm over ALMotion, as an engine [`Arm`].
//!
//! - `command` sends `setAngles(names, angles, fractionMaxSpeed)` once per control period, with the
//!   fraction bounded by [`NaoConfig::speed_fraction`]; the engine's safety decorators (limits, speed,
//!   e-stop) sit in front of this arm, so nothing reaches the robot unchecked. It does not wait for the
//!   reply (setAngles is fire-and-forget on the robot too): the reply, or the robot's error, is collected
//!   by the next `command` or `read`, so a slow round trip (Wi-Fi, a busy robot) does not stretch the
//!   control period. At most [`MAX_COMMANDS_IN_FLIGHT`] may be unanswered: past that, `command` waits for
//!   the oldest, so a stalled robot slows the loop (and then times out) instead of piling up targets.
//! - `read` sends `getAngles(names, true)` (encoders) and `getStiffnesses(names)` together and waits for
//!   both, one round trip, for at most [`NaoConfig::read_wait`]. If the replies are late, it returns the
//!   last reading, stamped with the time it was asked for (so its age shows), and takes the late replies
//!   at the next `read`. A reading older than [`NaoConfig::stand_in_max_age`] (100 ms) does not stand
//!   in: then `read` waits for the fresh one, up to the call timeout, and fails after it.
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

use crate::client::{
    parse_url, reply_value, ClientError, ConnectOptions, Credentials, Endpoint, MetaObject, PendingCall,
    Session,
};
use crate::message::{Address, Message};
use crate::signature::Sig;
use crate::value::Value;
use softgrasp_hal::clock::Clock;
use softgrasp_hal::devices::{Arm, ArmState, DeviceError, LinkState};
use softgrasp_hal::joints::{Joint, JointAngles};
use std::collections::VecDeque;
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
    /// How long `read` waits for fresh angles before it returns the last reading (a fraction of the
    /// control period, so the period holds when one round trip is slow).
    pub read_wait: Duration,
    /// The oldest reading `read` may return in place of a late one. Older than this, `read` waits for
    /// the fresh one (up to the call timeout): the engine holds the arm where a reading says it is, so a
    /// stale one would pull the arm back.
    pub stand_in_max_age: Duration,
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
            read_wait: Duration::from_millis(4),
            stand_in_max_age: Duration::from_millis(100),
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
    /// setAngles sent and not yet answered, oldest first.
    commands: VecDeque<InFlight>,
    /// The getAngles + getStiffnesses pair in flight, if a `read` returned before its replies.
    reading: Option<InFlightRead>,
    /// The newest complete reading, returned while a fresher one is late.
    last_state: Option<ArmState>,
}

/// At most this many setAngles unanswered at once: a quarter second at 100 Hz, so a robot (or link) that
/// hiccups for tens of milliseconds does not stretch the control period, while one that stalls is
/// noticed by the oldest call's timeout long before the queue is full.
pub const MAX_COMMANDS_IN_FLIGHT: usize = 25;

/// A call sent on one connection and not yet answered.
struct InFlight {
    call: PendingCall,
    motion: Arc<Motion>,
    sent: Instant,
}

struct InFlightRead {
    angles: InFlight,
    stiffness: PendingCall,
    angles_reply: Option<Message>,
    stiffness_reply: Option<Message>,
    /// Engine clock when asked: the reading's time (its age is never understated).
    asked_at: f64,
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
            commands: VecDeque::new(),
            reading: None,
            last_state: None,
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

    /// The connection for a control call. Calls still in flight on a connection that has since been
    /// lost are dropped (never resent); if the engine has not heard of that loss yet, it hears it now.
    fn current_motion(&mut self) -> Result<Arc<Motion>, DeviceError> {
        let motion = match self.motion() {
            Ok(m) => m,
            Err(e) => {
                self.forget_in_flight();
                return Err(e);
            }
        };
        let stale = self.commands.iter().any(|f| !Arc::ptr_eq(&f.motion, &motion))
            || self
                .reading
                .as_ref()
                .is_some_and(|r| !Arc::ptr_eq(&r.angles.motion, &motion));
        if stale {
            let unanswered = self.commands.len();
            self.forget_in_flight();
            self.last_command = None;
            return Err(DeviceError::Disconnected {
                device: self.describe.clone(),
                reason: format!(
                    "the link was lost and made again while {unanswered} setAngles were unanswered; \
                     none is resent"
                ),
            });
        }
        Ok(motion)
    }

    fn forget_in_flight(&mut self) {
        self.commands.clear();
        self.reading = None;
        self.last_state = None;
    }

    /// Take the answers of earlier setAngles; the first error (the robot's refusal, a timeout, a lost
    /// link) is returned. Waits for the oldest only while more than `room` are unanswered.
    fn collect_commands(&mut self, motion: &Arc<Motion>, room: usize) -> Result<(), DeviceError> {
        let timeout = self.config.call_timeout;
        while let Some(oldest) = self.commands.front() {
            let crowded = self.commands.len() > room;
            let waited = oldest.sent.elapsed();
            let budget = if crowded {
                timeout.saturating_sub(waited)
            } else {
                Duration::ZERO
            };
            let polled = oldest.call.poll(budget);
            let unanswered_for = oldest.sent.elapsed();
            let answer = match polled {
                Ok(None) if unanswered_for < timeout => {
                    if crowded {
                        continue;
                    }
                    return Ok(());
                }
                Ok(None) => self.commands.pop_front().map(|f| Err(f.call.give_up(timeout))),
                Ok(Some(m)) => self
                    .commands
                    .pop_front()
                    .map(|f| reply_value(&m, &Sig::Void, f.call.what()).map(|_| ())),
                Err(e) => self.commands.pop_front().map(|_| Err(e)),
            };
            if let Some(answer) = answer {
                self.settle(motion, answer)?;
            }
        }
        Ok(())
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
        let motion = self.current_motion()?;
        // Earlier setAngles answer first (their errors are the caller's to hear), and no reading taken
        // before this call may pass for one taken after it.
        self.collect_commands(&motion, 0)?;
        self.reading = None;
        self.last_state = None;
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

    /// Put getAngles (encoders) and getStiffnesses in flight together: one round trip for both.
    fn start_read(&mut self, motion: &Arc<Motion>) -> Result<InFlightRead, DeviceError> {
        let asked_at = self.clock.now();
        let started = motion
            .session
            .start(
                motion.address(motion.get_angles),
                &Sig::Tuple(vec![Sig::Dynamic, Sig::Bool], None),
                &Value::Tuple(vec![self.names.clone(), Value::Bool(true)]),
                "ALMotion.getAngles",
            )
            .and_then(|angles| {
                let stiffness = motion.session.start(
                    motion.address(motion.get_stiffnesses),
                    &Sig::Tuple(vec![Sig::Dynamic], None),
                    &Value::Tuple(vec![self.names.clone()]),
                    "ALMotion.getStiffnesses",
                )?;
                Ok((angles, stiffness))
            });
        let (angles, stiffness) = self.settle(motion, started)?;
        Ok(InFlightRead {
            angles: InFlight {
                call: angles,
                motion: motion.clone(),
                sent: Instant::now(),
            },
            stiffness,
            angles_reply: None,
            stiffness_reply: None,
            asked_at,
        })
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
        let motion = self.current_motion()?;
        self.collect_commands(&motion, MAX_COMMANDS_IN_FLIGHT)?;
        let mut reading = match self.reading.take() {
            Some(r) => r,
            None => self.start_read(&motion)?,
        };
        let timeout = self.config.call_timeout;
        let now = self.clock.now();
        // A recent reading may stand in while the fresh one is late.
        let max_age = self.config.stand_in_max_age.min(timeout).as_secs_f64();
        let stand_in = self.last_state.filter(|s| now - s.time < max_age);
        let until = reading.angles.sent
            + if stand_in.is_some() {
                self.config.read_wait.min(timeout)
            } else {
                timeout
            };
        let polled = (|| {
            if reading.angles_reply.is_none() {
                let left = until.saturating_duration_since(Instant::now());
                reading.angles_reply = reading.angles.call.poll(left)?;
            }
            if reading.angles_reply.is_some() && reading.stiffness_reply.is_none() {
                let left = until.saturating_duration_since(Instant::now());
                reading.stiffness_reply = reading.stiffness.poll(left)?;
            }
            Ok::<_, ClientError>(())
        })();
        if let Err(e) = polled {
            return self.settle(&motion, Err(e));
        }
        let (Some(angles), Some(stiffness)) = (&reading.angles_reply, &reading.stiffness_reply) else {
            if reading.angles.sent.elapsed() < timeout {
                if let Some(last) = stand_in {
                    self.reading = Some(reading);
                    return Ok(last);
                }
            }
            let late = if reading.angles_reply.is_none() {
                reading.angles.call
            } else {
                reading.stiffness
            };
            return self.settle(&motion, Err(late.give_up(timeout)));
        };
        let floats = Sig::List(Box::new(Sig::Float));
        let replies = reply_value(angles, &floats, "ALMotion.getAngles")
            .and_then(|a| Ok((a, reply_value(stiffness, &floats, "ALMotion.getStiffnesses")?)));
        let (angles, stiffness) = self.settle(&motion, replies)?;
        let measured = JointAngles(self.five(&angles, "getAngles")?);
        let stiffness = self.five(&stiffness, "getStiffnesses")?;
        let state = ArmState {
            time: reading.asked_at,
            measured,
            commanded: self.last_command.unwrap_or(measured),
            // The weakest joint: what the arm can be trusted to hold.
            stiffness: stiffness.iter().copied().fold(f64::INFINITY, f64::min),
        };
        self.last_state = Some(state);
        // Answers to earlier setAngles that came in while this read waited are heard now, not a period
        // later.
        self.collect_commands(&motion, MAX_COMMANDS_IN_FLIGHT)?;
        Ok(state)
    }

    fn command(&mut self, target: &JointAngles) -> Result<(), DeviceError> {
        if target.0.iter().any(|a| !a.is_finite()) {
            return Err(DeviceError::Refused {
                device: self.describe.clone(),
                reason: format!("non-finite target {target:?}"),
            });
        }
        let motion = self.current_motion()?;
        self.collect_commands(&motion, MAX_COMMANDS_IN_FLIGHT - 1)?;
        let args = Value::Tuple(vec![
            self.names.clone(),
            Value::dyn_floats(target.0.iter().map(|&a| a as f32)),
            Value::Float(self.config.speed_fraction as f32),
        ]);
        let params = Sig::parse(SET_ANGLES.1).unwrap_or(Sig::Dynamic);
        let started = motion.session.start(
            motion.address(motion.set_angles),
            &params,
            &args,
            "ALMotion.setAngles",
        );
        let call = self.settle(&motion, started)?;
        self.commands.push_back(InFlight {
            call,
            motion,
            sent: Instant::now(),
        });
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
