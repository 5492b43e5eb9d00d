//! Frame time of the operator app: every screen drawn at 160x48 (and 80x24) into a ratatui TestBackend
//! from a model fed by a real simulated engine with every pane live: loss curves of both network
//! families, the IK histograms and modulation curves, 20 s of joint traces, a poked gripper, the cubes,
//! a full log. Goal (issue 6): under 2 ms a frame at 160x48.
//!
//! `CARGO_TARGET_DIR=... cargo bench -p softgrasp --bench render`

// The app's model and view are modules of the binary; the bench compiles the same files.
#[allow(dead_code, unused_imports)]
#[path = "../src/app/host.rs"]
mod host;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/image.rs"]
mod image;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/jog.rs"]
mod jog;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/keymap.rs"]
mod keymap;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/model.rs"]
mod model;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/replay.rs"]
mod replay;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/screens/mod.rs"]
mod screens;
#[allow(dead_code, unused_imports)]
#[path = "../src/app/view.rs"]
mod view;

/// host.rs promotes its engine thread to real-time priority under --realtime (tui/src/setup.rs, which
/// needs the whole binary); the bench starts no engine thread, so it has nothing to promote.
mod setup {
    pub fn promote_engine_thread() {}
}

use criterion::{criterion_group, criterion_main, Criterion};
use keymap::KeyMap;
use model::{Tab, UiModel};
use ratatui::backend::TestBackend;
use ratatui::Terminal;
use softgrasp_engine::engine::Monitor;
use softgrasp_engine::Command;

fn live_model() -> UiModel {
    let (mut engine, _world) = softgrasp_eval::sim_engine(&Default::default(), 3);
    engine.set_monitor(Some(Monitor::new(0.1, 0.05)));
    let mut m = UiModel::default();
    let script = [
        "babble modulation samples=30",
        "train modulation epochs=300",
        "babble ik samples=300",
        "train ik epochs=200",
        "move 0.3,-0.4,0.9,0.85,0 speed=0.3",
        "poke 0.05,0.03,0.01",
        "wait 0.5",
    ];
    for line in script {
        let cmd: Command = line.parse().expect("bench script line");
        engine.submit(cmd).expect("bench command accepted");
        // Feed the model as the app does: every event, and the state at the app's snapshot rate.
        let mut ticks = 0u64;
        while engine.is_busy() && ticks < 2_000_000 {
            engine.tick().expect("tick");
            ticks += 1;
            if ticks.is_multiple_of(3) {
                for e in engine.drain_events() {
                    m.apply_event(&e);
                }
                m.apply_state(engine.state());
            }
        }
        for _ in 0..10 {
            engine.tick().expect("tick");
        }
        for e in engine.drain_events() {
            m.apply_event(&e);
        }
        m.apply_state(engine.state());
    }
    m
}

fn render(c: &mut Criterion) {
    let keys = KeyMap::default();
    let mut m = live_model();
    assert!(m.loss.len() >= 5, "bench model has loss curves");
    assert!(m.state.as_ref().is_some_and(|s| s.learned.ik.is_some()));
    for (w, h) in [(160u16, 48u16), (80, 24)] {
        let mut term = Terminal::new(TestBackend::new(w, h)).expect("test backend");
        for tab in Tab::ALL {
            m.tab = tab;
            c.bench_function(&format!("frame {w}x{h} {}", tab.title()), |b| {
                b.iter(|| {
                    term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
                })
            });
        }
    }
    // The camera screen with the simulator's 640x480 frame: halfblocks (what tmux and SSH get), then
    // ratatui-image's kitty and sixel encoders: a frame drawn from the encoding kept since the last camera
    // image (the frames between two images), a frame with a new image (at most 5 a second: the UI thread
    // hands it to the encoder thread and draws the previous encoding, the encoder thread kept busy by a
    // new image every frame), and a new image's encoding on the encoder thread until it is drawn.
    m.tab = Tab::Camera;
    // The simulator's camera detects cubes but renders no pixels: a 640x480 frame (what a real camera
    // gives) with a gradient and two cube-sized squares stands in for one.
    let rgb: Vec<u8> = (0..640u32 * 480)
        .flat_map(|i| {
            let (x, y) = (i % 640, i / 640);
            let cube = (300..340).contains(&x) && (200..240).contains(&y)
                || (420..450).contains(&x) && (120..150).contains(&y);
            if cube {
                [240, 240, 240]
            } else {
                [(x / 3) as u8, (y / 2) as u8, 90]
            }
        })
        .collect();
    let mut state = m.state.clone().expect("bench model has a state");
    let t = state.time + 1.0;
    state.frame = Some((
        t,
        softgrasp_engine::devices::Frame {
            width: 640,
            height: 480,
            rgb: std::sync::Arc::new(rgb),
        },
    ));
    m.frame = None;
    m.apply_state(state);
    assert!(m.frame.is_some(), "bench model has a camera frame");
    let mut term = Terminal::new(TestBackend::new(160, 48)).expect("test backend");
    c.bench_function("frame 160x48 Camera halfblocks", |b| {
        b.iter(|| {
            term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
        })
    });
    for p in [
        ratatui_image::picker::ProtocolType::Kitty,
        ratatui_image::picker::ProtocolType::Sixel,
    ] {
        *m.camera_image.borrow_mut() = Some(image::CameraImage::with_protocol(p).expect("encoder thread"));
        let name = image::protocol_name(p);
        let wait = std::time::Duration::from_secs(60);
        // A first encoding to draw.
        term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
        let encoded = |m: &model::UiModel| {
            m.camera_image
                .borrow_mut()
                .as_mut()
                .is_some_and(|ci| ci.wait_encoded(wait))
        };
        assert!(encoded(&m), "{name} encoder thread");
        c.bench_function(&format!("frame 160x48 Camera {name} cached"), |b| {
            b.iter(|| {
                term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
            })
        });
        c.bench_function(
            &format!("frame 160x48 Camera {name} new image (UI thread)"),
            |b| {
                b.iter(|| {
                    if let Some((_, t, _)) = m.frame.as_mut() {
                        *t += 0.2;
                    }
                    term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
                })
            },
        );
        assert!(encoded(&m), "{name} encoder thread");
        c.bench_function(
            &format!("frame 160x48 Camera {name} new image until drawn (encoder thread)"),
            |b| {
                b.iter(|| {
                    if let Some((_, t, _)) = m.frame.as_mut() {
                        *t += 0.2;
                    }
                    term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
                    assert!(encoded(&m), "{name} encoder thread");
                    term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
                })
            },
        );
    }
    *m.camera_image.borrow_mut() = None;
    // The Replay screen of the shipped grasp session, paused at 3 s with its timeline marks, the other
    // screens fed by the replay.
    let mut m = replay_model();
    for (w, h) in [(160u16, 48u16), (80, 24)] {
        let mut term = Terminal::new(TestBackend::new(w, h)).expect("test backend");
        for tab in [Tab::Replay, Tab::Task] {
            m.tab = tab;
            c.bench_function(&format!("frame {w}x{h} {} (replaying)", tab.title()), |b| {
                b.iter(|| {
                    term.draw(|f| view::draw(f, &m, &keys)).expect("draw");
                })
            });
        }
    }
}

fn replay_model() -> UiModel {
    use softgrasp_engine::session::replay::{ReplayMode, ReplaySource};
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../sessions/grasp/session.mcap");
    let src = ReplaySource::open(std::path::Path::new(path), ReplayMode::Watch).expect("grasp session");
    let mut engine = src.build_engine(true).expect("replay engine");
    engine.set_monitor(Some(host::display_monitor()));
    let mut driver = replay::ReplayDriver::new(src);
    driver
        .control(&mut engine, replay::ReplayControl::TogglePause)
        .expect("pause");
    driver
        .control(&mut engine, replay::ReplayControl::SeekTo(3.0))
        .expect("seek");
    let mut m = UiModel::default();
    loop {
        let mut state = engine.state();
        let (events, _, status) = driver.publish(&mut state.job);
        let marked = status.markers.is_some();
        m.replay = Some(status);
        for e in &events {
            m.apply_event(e);
        }
        m.apply_state(state);
        if marked {
            return m;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_secs(1));
    targets = render
}
criterion_main!(benches);
