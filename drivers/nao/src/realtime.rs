//! Real-time scheduling for the thread that streams commands to the robot.
//!
//! A 100 Hz control loop on a shared Linux machine misses periods by 5-25 ms whenever other work is
//! runnable (measured with a bare sleep loop on the 2-core CI machine at load 4: 27 late periods a minute
//! at default scheduling, none under SCHED_FIFO). A robot PC runs its control loop as ros2_control does:
//! SCHED_FIFO at a middle priority, asked for explicitly (`--realtime`), refused with a clear error when
//! the process may not (it needs root or CAP_SYS_NICE, or an rtprio limit in limits.conf).
//!
//! FIFO threads are not time-sliced, so only a thread that sleeps every period may hold this priority:
//! the engine's control loop does. The kernel's RT throttling (sched_rt_runtime_us, 95 % by default) is
//! the backstop against a runaway loop.

/// Why the thread could not be made real-time.
#[derive(Debug, thiserror::Error)]
pub enum RealtimeError {
    #[error(
        "real-time priority {priority} refused ({reason}); run as root, give the binary CAP_SYS_NICE \
         (setcap cap_sys_nice+ep), or set an rtprio limit for this user in /etc/security/limits.conf"
    )]
    Refused { priority: i32, reason: String },
    #[error("real-time priority {priority} is outside 1..=99")]
    BadPriority { priority: i32 },
    #[error("real-time scheduling is only supported on Linux")]
    Unsupported,
}

/// The priority `--realtime` uses when none is given: above the kernel's default threaded IRQs (50) is
/// not wanted, below them and above every normal thread is.
pub const DEFAULT_PRIORITY: i32 = 40;

/// Make the calling thread SCHED_FIFO at `priority` (1..=99).
pub fn promote_current_thread(priority: i32) -> Result<(), RealtimeError> {
    if !(1..=99).contains(&priority) {
        return Err(RealtimeError::BadPriority { priority });
    }
    imp::promote(priority)
}

/// The calling thread's scheduling policy, for reports: "SCHED_FIFO 40" or "SCHED_OTHER".
pub fn current_policy() -> String {
    imp::policy()
}

#[cfg(target_os = "linux")]
mod imp {
    use super::RealtimeError;

    pub fn promote(priority: i32) -> Result<(), RealtimeError> {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param that outlives the call.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Ok(())
        } else {
            Err(RealtimeError::Refused {
                priority,
                reason: std::io::Error::last_os_error().to_string(),
            })
        }
    }

    pub fn policy() -> String {
        // SAFETY: pid 0 is the calling thread; the calls only read its scheduling attributes.
        let policy = unsafe { libc::sched_getscheduler(0) };
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: as above; `param` is a valid out-pointer.
        let rc = unsafe { libc::sched_getparam(0, &mut param) };
        match policy {
            libc::SCHED_FIFO if rc == 0 => format!("SCHED_FIFO {}", param.sched_priority),
            libc::SCHED_RR if rc == 0 => format!("SCHED_RR {}", param.sched_priority),
            libc::SCHED_OTHER => "SCHED_OTHER".to_string(),
            other => format!("policy {other}"),
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    use super::RealtimeError;

    pub fn promote(_priority: i32) -> Result<(), RealtimeError> {
        Err(RealtimeError::Unsupported)
    }

    pub fn policy() -> String {
        "default".to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priorities_outside_the_fifo_range_are_refused_before_asking_the_kernel() {
        for p in [0, -1, 100] {
            assert!(matches!(
                promote_current_thread(p),
                Err(RealtimeError::BadPriority { priority }) if priority == p
            ));
        }
    }

    #[test]
    fn a_promoted_thread_reports_fifo_or_the_refusal_names_the_fix() {
        // Run in its own thread: the test harness's threads keep their policy.
        let outcome = std::thread::spawn(|| (promote_current_thread(DEFAULT_PRIORITY), current_policy()))
            .join()
            .expect("the probe thread does not panic");
        match outcome {
            (Ok(()), policy) => assert_eq!(policy, format!("SCHED_FIFO {DEFAULT_PRIORITY}")),
            (Err(e), policy) => {
                assert_eq!(policy, "SCHED_OTHER");
                assert!(e.to_string().contains("CAP_SYS_NICE"), "{e}");
            }
        }
    }
}
