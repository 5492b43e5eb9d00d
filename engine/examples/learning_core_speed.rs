//! IK inference and one 4-joint CPG reach, timed in wall and in CPU time (CPU time stays meaningful when
//! the 2-core machine is shared). `cargo run --release -p softgrasp-engine --example learning_core_speed`
use softgrasp_engine::cpg::{CpgAction, CpgParams};
use softgrasp_engine::mlp::synthetic::inverse_model_samples;
use softgrasp_engine::mlp::*;
use std::hint::black_box;
/// CPU seconds of this process (utime + stime from /proc, 10 ms ticks): robust when the machine is shared.
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
fn main() {
    let (xs, _) = inverse_model_samples(100, 3);
    let mlp = Mlp::new(&[6, 25, 25, 4], Activation::Sigmoid, Activation::Sigmoid, 1);
    let mut out = [0.0; 4];
    let n = 2_000_000;
    let (st, c0) = (std::time::Instant::now(), cpu());
    for i in 0..n {
        mlp.forward_into(black_box(&xs[i % 100]), &mut out);
        black_box(out[0]);
    }
    println!(
        "forward_into: wall {:.3} us, cpu {:.3} us",
        st.elapsed().as_secs_f64() / n as f64 * 1e6,
        (cpu() - c0) / n as f64 * 1e6
    );
    let p = CpgParams::default();
    let m = 3000;
    let (st, c0) = (std::time::Instant::now(), cpu());
    let mut dur = 0.0;
    for _ in 0..m {
        let mut a = CpgAction::new(
            black_box(&[0.2, -0.4, 0.6, 0.9]),
            black_box(&[0.3, -0.7, 0.5, -0.2]),
            &p,
        );
        dur = a.duration();
        while !a.is_done() {
            black_box(a.advance(0.02)[0]);
        }
    }
    let (w, c) = (st.elapsed().as_secs_f64() / m as f64, (cpu() - c0) / m as f64);
    println!("cpg reach (4 joints, {dur:.3} s robot time, 20 ms period): wall {:.1} us ({:.0}x), cpu {:.1} us ({:.0}x real time)", w * 1e6, dur / w, c * 1e6, dur / c);
}
