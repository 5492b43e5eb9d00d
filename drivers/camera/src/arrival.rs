//! When was a frame captured? A live source's frames come with no capture time OpenCV can give (FFmpeg
//! reports a made-up one for MJPEG over HTTP; V4L2's buffer timestamp is handled by the capture), so it
//! is estimated from when the grab thread got each frame.
//!
//! A source sends frames on a schedule, one every period. A frame can reach the grab thread late (the
//! network, a busy core, a backlog queued while the thread was stalled) but never before it arrived. So
//! over the last frames the *lower envelope* of the grab times, `min over j of (g_j + (k - j) P)`, is
//! the schedule the frames kept when nothing delayed them, and frame k's point on it is a time frame k
//! cannot have arrived much before, nor (by more than the shortest decode) after. A frame drained from a
//! backlog after a stall gets its place on the schedule, not the time it was drained: it never passes for
//! a new one. Frames the source dropped, and the burst FFmpeg hands out at opening, only push the
//! envelope earlier. The stamp is that point less the source's latency (capture to arrival: exposure,
//! encoding, transport; one frame period unless configured), so a frame stamped at or after T was
//! captured at or after T, so far as the latency allowance holds.
//!
//! The first frames after opening, before the period is known, are not stamped.

use std::collections::VecDeque;

/// Grabs remembered for the period and the envelope.
const WINDOW: usize = 64;
/// Grabs seen before any frame is stamped.
const WARMUP_GRABS: usize = 8;

/// The stamp of one grabbed frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamp {
    /// Capture time (lower bound), clock seconds; None during the warm-up.
    pub time: Option<f64>,
    /// Frames the source sent that never arrived, counted when a window of grabs is complete.
    pub dropped: u64,
}

#[derive(Debug, Clone)]
pub struct ArrivalTiming {
    /// Configured capture-to-arrival latency, clock seconds.
    latency: Option<f64>,
    /// Clock seconds per wall second.
    rate: f64,
    /// Recent grab returns, clock seconds, with their frame numbers.
    grabs: VecDeque<(u64, f64)>,
    /// Grabs since opening.
    count: u64,
    /// The grabs of the window being counted for drops: the first one's time and number.
    drop_window: Option<(u64, f64)>,
}

impl ArrivalTiming {
    pub fn new(rate: f64, latency: Option<f64>) -> ArrivalTiming {
        ArrivalTiming {
            latency,
            rate,
            grabs: VecDeque::with_capacity(WINDOW),
            count: 0,
            drop_window: None,
        }
    }

    /// The frame period as delivered: the time the remembered grabs span over their count, clock
    /// seconds. Frames that come in bursts count as the frames they are.
    pub fn period(&self) -> Option<f64> {
        let n = self.grabs.len();
        if n < WARMUP_GRABS {
            return None;
        }
        let span = self.grabs.back()?.1 - self.grabs.front()?.1;
        (span > 0.0).then(|| span / (n - 1) as f64)
    }

    /// Frames per wall second.
    pub fn fps(&self) -> Option<f64> {
        self.period().map(|p| self.rate / p)
    }

    /// The median interval between the remembered grabs: the source's own period, which neither a
    /// few missing frames nor a few bunched ones move.
    fn nominal_period(&self) -> Option<f64> {
        let mut d: Vec<f64> = self
            .grabs
            .iter()
            .zip(self.grabs.iter().skip(1))
            .map(|(a, b)| b.1 - a.1)
            .collect();
        if d.len() < WARMUP_GRABS {
            return None;
        }
        d.sort_by(f64::total_cmp);
        Some(d[d.len() / 2])
    }

    /// A frame the grab thread got at `arrived` (clock seconds). `kernel`: a capture time the device
    /// itself gave, used as it is.
    pub fn frame(&mut self, arrived: f64, kernel: Option<f64>) -> Stamp {
        let k = self.count;
        self.count += 1;
        // The burst FFmpeg hands out at opening would make the period look shorter than it is.
        if k < WARMUP_GRABS as u64 {
            return Stamp {
                time: kernel,
                dropped: 0,
            };
        }
        if self.grabs.len() == WINDOW {
            self.grabs.pop_front();
        }
        self.grabs.push_back((k, arrived));
        let dropped = self.count_drops(k, arrived);
        // The envelope's slope: the shorter of the delivered and the median period. The delivered one
        // runs long while a backlog is still queued after a stall (its frames not yet counted), which
        // would put the schedule late; the median runs short while a backlog drains; short only puts
        // the stamps early.
        let slope = match (self.period(), self.nominal_period()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        let time = match (kernel, slope) {
            (Some(t), _) => Some(t),
            (None, Some(p)) => {
                let envelope = self
                    .grabs
                    .iter()
                    .map(|&(j, g)| g + (k - j) as f64 * p)
                    .fold(f64::INFINITY, f64::min);
                Some(envelope - self.latency.unwrap_or_else(|| self.period().unwrap_or(p)))
            }
            (None, None) => None,
        };
        Stamp { time, dropped }
    }

    /// Once a window of grabs is complete: the frames its span should have held at the source's
    /// period, less the frames it did hold.
    fn count_drops(&mut self, k: u64, arrived: f64) -> u64 {
        let Some((first, since)) = self.drop_window else {
            self.drop_window = Some((k, arrived));
            return 0;
        };
        if k - first + 1 < WINDOW as u64 {
            return 0;
        }
        self.drop_window = Some((k, arrived));
        match self.nominal_period().filter(|p| *p > 0.0) {
            Some(p) => (((arrived - since) / p).round() as u64 + 1).saturating_sub(k - first + 1),
            None => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A source producing a frame every `period` from t = 0 (frames in `missing` never sent), decoded
    /// in `decode`, read by a grabber that is busy (not grabbing) during `stalls`: when each grab
    /// returned, and the true capture time of the frame it returned (frames arrive `transport` after
    /// capture).
    fn grabs(
        period: f64,
        decode: f64,
        transport: f64,
        stalls: &[(f64, f64)],
        missing: &[usize],
        until: f64,
    ) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let mut t = 0.0;
        let mut next = 0usize;
        while t < until {
            if let Some(&(_, to)) = stalls.iter().find(|(from, to)| t >= *from && t < *to) {
                t = to;
            }
            while missing.contains(&next) {
                next += 1;
            }
            let captured = next as f64 * period;
            let arrived = t.max(captured + transport) + decode;
            out.push((arrived, captured));
            next += 1;
            t = arrived + 0.0005;
        }
        out
    }

    #[test]
    fn no_stamp_is_later_than_the_capture_even_after_a_stall() {
        for (period, decode) in [(0.05, 0.003), (1.0 / 30.0, 0.006), (0.05, 0.012)] {
            let mut timing = ArrivalTiming::new(1.0, None);
            let mut lag = Vec::new();
            let frames = grabs(period, decode, 0.004, &[(2.0, 3.7), (5.1, 5.3)], &[77, 78], 8.0);
            for &(arrived, captured) in &frames {
                if let Some(t) = timing.frame(arrived, None).time {
                    assert!(
                        t <= captured + 1e-9,
                        "period {period}: frame captured at {captured:.4} stamped {t:.4} (arrived {arrived:.4})"
                    );
                    lag.push(captured - t);
                }
            }
            assert!(
                lag.len() >= frames.len() - 2 * WARMUP_GRABS,
                "all but the warm-up are stamped"
            );
            let fps = timing.fps().unwrap();
            assert!((fps - 1.0 / period).abs() < 0.05 / period, "fps {fps}");
        }
    }

    #[test]
    fn on_a_steady_stream_the_stamp_is_the_latency_allowance_early() {
        for (period, decode, transport) in [(0.05, 0.003, 0.004), (1.0 / 30.0, 0.006, 0.001)] {
            let mut timing = ArrivalTiming::new(1.0, None);
            let mut lag = Vec::new();
            for (arrived, captured) in grabs(period, decode, transport, &[], &[], 6.0) {
                if let Some(t) = timing.frame(arrived, None).time {
                    lag.push(captured - t);
                }
            }
            // One period (the default allowance) less what transport and decoding already took.
            let want = period - transport - decode;
            for l in &lag {
                assert!(
                    (l - want).abs() < 0.002,
                    "period {period}: lag {l:.4}, want {want:.4}"
                );
            }
        }
    }

    #[test]
    fn frames_drained_after_a_stall_keep_their_place_on_the_schedule() {
        let mut timing = ArrivalTiming::new(1.0, Some(0.0));
        for (arrived, captured) in grabs(0.05, 0.003, 0.002, &[(2.0, 3.0)], &[], 3.4) {
            let t = timing.frame(arrived, None).time;
            if arrived > 3.0 && arrived < 3.06 {
                // Draining 20 queued frames: each is stamped at its own time, not when drained.
                let t = t.expect("stamped");
                assert!(
                    t <= captured + 0.002 + 0.003 + 1e-9,
                    "{t} for a frame captured at {captured}"
                );
                assert!(t > captured - 0.01, "{t} for a frame captured at {captured}");
            }
        }
    }

    #[test]
    fn warm_up_frames_are_not_stamped_and_missing_frames_count_as_dropped() {
        let mut timing = ArrivalTiming::new(1.0, Some(0.0));
        let frames = grabs(0.05, 0.003, 0.002, &[], &[100, 150, 151], 12.0);
        let mut dropped = 0;
        for (i, &(arrived, _)) in frames.iter().enumerate() {
            let s = timing.frame(arrived, None);
            if i < WARMUP_GRABS {
                assert_eq!(s.time, None);
            }
            dropped += s.dropped;
        }
        assert_eq!(dropped, 3);
        // A stall drained afterwards drops nothing.
        let mut timing = ArrivalTiming::new(1.0, None);
        let dropped: u64 = grabs(0.05, 0.003, 0.002, &[(2.0, 3.0)], &[], 12.0)
            .into_iter()
            .map(|(arrived, _)| timing.frame(arrived, None).dropped)
            .sum();
        assert_eq!(dropped, 0);
    }

    #[test]
    fn a_device_timestamp_is_used_as_it_is() {
        let mut timing = ArrivalTiming::new(1.0, None);
        assert_eq!(timing.frame(1.01, Some(0.97)).time, Some(0.97));
    }
}
