//! The e-stop and the deadman on the simulator clock (issue #10 goals: halt within one control
//! period; deadman stop within 200 ms). The wall-clock figures come from softgrasp-eval's `examples/safety_bench.rs`.
use super::*;
use crate::joints::JointAngles;
use crate::test_support::sim_engine;

const FAR: JointAngles = JointAngles([0.3, -0.9, 0.8, 1.2, 0.0]);

fn commanded(engine: &mut Engine) -> JointAngles {
    engine.state().arm.map(|a| a.commanded).unwrap()
}

/// The arm's command does not change over `seconds` of ticks (and the job makes no progress).
fn assert_held(engine: &mut Engine, seconds: f64) {
    // The state's reading is from the start of the last tick; one more tick reads every command sent.
    let _ = engine.tick();
    let held = commanded(engine);
    let until = engine.clock.now() + seconds;
    while engine.clock.now() < until {
        let _ = engine.tick();
        engine.clock.sleep_until(engine.clock.now() + 0.01);
        assert_eq!(commanded(engine), held, "the arm moved after the stop");
    }
}

#[test]
fn an_estop_from_another_thread_halts_the_move_within_one_control_period() {
    let (mut engine, sim) = sim_engine(&Default::default(), 1);
    let period = 0.01;
    engine
        .submit(Command::Move {
            joints: FAR,
            speed: Some(0.15),
        })
        .unwrap();
    for _ in 0..30 {
        engine.tick().unwrap();
    }
    let before = commanded(&mut engine);
    // Latched from outside the engine (as the TUI's key or a signal does), between two ticks.
    let t0 = engine.clock.now();
    engine.estop_handle().trigger("test");
    let _ = engine.tick();
    let after = commanded(&mut engine);
    assert!(engine.clock.now() - t0 <= period + 1e-9);
    // The hold is at the measured angles, not the last target, and not further along the path.
    let measured = sim.joints();
    for j in 0..5 {
        assert!(
            (after.0[j] - measured.0[j]).abs() < 0.01,
            "joint {j}: {after:?} vs {measured:?}"
        );
    }
    assert_ne!(after, before, "the command changed to the hold");
    assert_held(&mut engine, 1.0);
    let events = engine.drain_events();
    assert!(events
        .iter()
        .any(|e| matches!(e, Event::EStop { reason, .. } if reason == "test")));
}

#[test]
fn silent_front_end_stops_the_arm_after_the_deadman_timeout() {
    let (mut engine, _sim) = sim_engine(&Default::default(), 1);
    engine.set_deadman(Some(0.2));
    engine
        .submit(Command::Move {
            joints: FAR,
            speed: Some(0.1),
        })
        .unwrap();
    // Heartbeats every 50 ms for half a second: the move goes on.
    let mut last_heartbeat = 0.0;
    while engine.clock.now() < 0.5 {
        if engine.clock.now() - last_heartbeat >= 0.05 {
            engine.heartbeat();
            last_heartbeat = engine.clock.now();
        }
        engine.tick().unwrap();
    }
    assert!(!engine.estop_handle().is_latched());
    // Then silence: the e-stop latches 200 ms after the last heartbeat, within one control period.
    while !engine.estop_handle().is_latched() {
        let _ = engine.tick();
        assert!(
            engine.clock.now() < last_heartbeat + 1.0,
            "the deadman never fired"
        );
    }
    let silent = engine.clock.now() - last_heartbeat;
    assert!(
        (0.2..=0.2 + 0.01 + 1e-9).contains(&silent),
        "stopped {silent} s after the last heartbeat"
    );
    let reason = engine.estop_handle().reason().unwrap();
    assert!(reason.starts_with("deadman: no heartbeat"), "{reason}");
    assert_held(&mut engine, 0.5);
}

fn jog(engine: &mut Engine, direction: i8) {
    engine
        .submit(Command::Jog {
            joint: crate::joints::Joint::RElbowYaw,
            direction,
            speed: Some(0.1),
        })
        .unwrap();
}

#[test]
fn a_held_jog_moves_one_joint_and_stops_a_lease_after_the_last_repeat() {
    let (mut engine, _sim) = sim_engine(&Default::default(), 1);
    let start = engine.state().arm.unwrap().commanded;
    // Key repeats every 40 ms for one second.
    let t0 = engine.clock.now();
    let mut last_repeat = t0;
    jog(&mut engine, 1);
    while engine.clock.now() < t0 + 1.0 {
        if engine.clock.now() - last_repeat >= 0.04 {
            jog(&mut engine, 1);
            last_repeat = engine.clock.now();
        }
        engine.tick().unwrap();
    }
    let moved = commanded(&mut engine);
    let yaw = crate::joints::Joint::RElbowYaw;
    let spec = yaw.spec();
    let want = 0.1 * spec.max_speed * 1.0;
    assert!(
        (moved[yaw] - start[yaw] - want).abs() < 0.1 * want,
        "{moved:?} from {start:?}"
    );
    for j in crate::joints::Joint::ALL.into_iter().filter(|j| *j != yaw) {
        assert_eq!(moved[j], start[j], "{j} moved");
    }
    // The key is let go (no release event): the jog ends one lease after the last repeat.
    engine.run_until_idle(5.0).unwrap();
    let ended = engine.clock.now() - last_repeat;
    assert!(
        (JOG_LEASE..=JOG_LEASE + 0.011).contains(&ended),
        "ended {ended} s after the last repeat"
    );
    assert_held(&mut engine, 0.5);
}

#[test]
fn jog_stop_ends_the_jog_at_once_and_a_jog_stops_at_the_safety_margin() {
    let (mut engine, _sim) = sim_engine(&Default::default(), 1);
    jog(&mut engine, -1);
    for _ in 0..10 {
        engine.tick().unwrap();
    }
    engine.submit(Command::JogStop).unwrap();
    assert!(!engine.is_busy(), "jog stop ends the job in the same call");
    assert_held(&mut engine, 0.3);
    // The wrist toward its limit for longer than the travel takes: the target stops at the margin.
    let wrist = crate::joints::Joint::RWristYaw;
    let margin = crate::safety::SafetyConfig::default().margin;
    let t0 = engine.clock.now();
    let wrist_jog = Command::Jog {
        joint: wrist,
        direction: 1,
        speed: Some(0.5),
    };
    while engine.clock.now() < t0 + 1.0 {
        engine.submit(wrist_jog.clone()).unwrap();
        engine.tick().unwrap();
    }
    let c = commanded(&mut engine);
    assert!((c[wrist] - (wrist.spec().max - margin)).abs() < 1e-9, "{c:?}");
    let yaw = crate::joints::Joint::RElbowYaw;
    // A jog while another job runs is refused, naming it.
    engine.submit(Command::JogStop).unwrap();
    engine
        .submit(Command::Move {
            joints: FAR,
            speed: Some(0.2),
        })
        .unwrap();
    let e = engine
        .submit(Command::Jog {
            joint: yaw,
            direction: 1,
            speed: None,
        })
        .unwrap_err();
    assert!(e.to_string().contains("job `move` is running"), "{e}");
}

#[test]
fn deadman_leaves_an_idle_arm_and_a_disarmed_engine_alone() {
    let (mut engine, _sim) = sim_engine(&Default::default(), 1);
    engine.set_deadman(Some(0.2));
    // Idle, no heartbeats for a second: nothing moves, nothing latches.
    engine.submit(Command::Wait { seconds: 1.0 }).unwrap();
    engine.run_until_idle(5.0).unwrap();
    assert!(!engine.estop_handle().is_latched());
    // Disarmed, a move with no heartbeat at all runs to its end.
    engine.set_deadman(None);
    engine
        .submit(Command::Move {
            joints: FAR,
            speed: Some(0.5),
        })
        .unwrap();
    engine.run_until_idle(30.0).unwrap();
    assert!(!engine.estop_handle().is_latched());
}
