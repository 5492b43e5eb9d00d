//! Tests of the simulator as a whole (kinematics has its own, in kinematics.rs).

use super::*;
use crate::clock::SimClock;

#[test]
fn probe_numbers() {
    let cfg = SimConfig::default();
    let cam = cfg.camera.torso_from_camera();
    let mount = cfg.hand_mount();
    let c = kinematics::workspace_centre();
    let p = kinematics::forward_with(&c, &mount);
    let g = cam.inverse() * p.gripper_centre;
    println!("gripper centre at workspace centre in camera: {g:?}");
    println!("hand at centre torso: {:?}", p.hand.translation.vector);
    let sim = Simulator::new(cfg, 1, Arc::new(SimClock::new()));
    let h = sim.handle();
    println!("rest hand cube in camera {:?} visible {}", h.hand_cube_in_camera(), h.cube_visible(0));
    // max rotvec norm over the workspace grid
    let mut worst = 0.0f64;
    let mut worst_q = c;
    let n = 12;
    for a in 0..=n { for b in 0..=n { for cc in 0..=n { for d in 0..=n {
        let f = |k: usize, i: usize| { let (lo, hi) = kinematics::TRAINED_WORKSPACE[k]; lo + (hi - lo) * i as f64 / n as f64 };
        let q = JointAngles([f(0,a), f(1,b), f(2,cc), f(3,d), 0.0]);
        let pc = cam.inverse() * kinematics::forward_with(&q, &mount).hand_cube;
        let r = pc.rotation.angle();
        if r > worst { worst = r; worst_q = q; }
    }}}}
    println!("worst rotvec norm {worst} at {worst_q:?}");
}
