//! Motor babbling (paper, sections II.B and III.A), as engine jobs:
//!
//! * [`ModulationBabble`]: each action gives every learned joint its own random α and runs one CPG
//!   plateau from where the arm stands; once the arm has settled, each joint's measured Δθ is one
//!   sample (α, Δθ). α is redrawn until the target stays inside the babbling range, so the arm never
//!   leaves it; a joint that still ends near a published limit is dropped (the paper's rule).
//! * [`IkBabble`]: random configurations of the four learned joints inside the babbling ranges
//!   (RWristYaw fixed), each reached with one CPG plateau (α from the modulation nets once trained, from
//!   the CPG's own plateau curve before), then one camera reading: the hand cube's pose and the measured
//!   angles are one sample; no detection, no sample.
//!
//! Every kept sample is appended to the attached data folder at once (see [`crate::dataset`]).

mod ik;
mod modulation;

pub use ik::{resolve_by_neighbours, IkBabble, RESOLVE_MIN_SAMPLES};
pub use modulation::ModulationBabble;

use crate::devices::DeviceError;
use crate::event::Event;
use crate::job::JobCtx;
use crate::joints::{Joint, JointAngles};

pub(super) fn near_limit(q: &JointAngles, joint: Joint, guard: f64) -> bool {
    let s = joint.spec();
    q[joint] < s.min + guard || q[joint] > s.max - guard
}

/// Count a refused move; tell the operator about the first and then every hundredth.
pub(super) fn refused(ctx: &mut JobCtx<'_>, count: &mut usize, e: &DeviceError) {
    *count += 1;
    if *count == 1 || count.is_multiple_of(100) {
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: format!("babbling: move {count} refused by the arm's safety, skipped: {e}"),
        });
    }
}

pub(crate) fn progress_event(ctx: &mut JobCtx<'_>, job: &str, done: u64, total: u64) {
    let time = ctx.now();
    ctx.emit(Event::JobProgress {
        time,
        job: job.to_string(),
        done,
        total,
    });
}

pub(super) fn start_warning(ctx: &mut JobCtx<'_>) {
    if ctx.learned.data_dir().is_none() {
        let time = ctx.now();
        ctx.emit(Event::Warning {
            time,
            message: "no data folder attached: samples are kept in memory only (`save DIR` or `load DIR` \
                      first to write each sample as it is taken)"
                .into(),
        });
    }
}
