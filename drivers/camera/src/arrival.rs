//! When was a frame captured? A live source's frames come with no capture time OpenCV can give (FFmpeg
//! reports a made-up one for MJPEG over HTTP; V4L2's buffer timestamp is handled by the capture), so it
//! is bounded from what the grab thread sees: when each grab started and when it returned.
//!
//! A grab that *waited* for its frame (it took clearly longer than decoding alone takes) got a frame
//! that arrived after the grab started, and no later than a decode before the grab returned. One that
//! returned at once got a frame that was already queued, of unknown age, but never newer than the frame
//! before it (frames arrive in order). So each frame has a lower bound on its arrival: for a waited one
//! the later of its grab's start and its return less twice the shortest decode seen, else the previous
//! frame's bound. The
//! stamp is that bound less the source's latency (capture to arrival: exposure, encoding, transport;
//! one frame period unless configured): a frame stamped at or after T was captured at or after T, so
//! far as the latency allowance holds, and a frame drained from a backlog after a stall never passes
//! for a new one.
//!
//! The first frames after opening, before the frame period and the decode time are known, are not
//! stamped (FFmpeg hands out what it buffered while probing the stream).

use std::collections::VecDeque;

/// Grabs remembered for the decode-time and frame-period estimates.
const WINDOW: usize = 64;
/// Grabs seen before any frame is stamped.
const WARMUP_GRABS: usize = 8;

/// The stamp of one grabbed frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamp {
    /// Capture time (lower bound), clock seconds; None during the warm-up.
    pub time: Option<f64>,
    /// Frames the source sent that never arrived, from the gap before this one.
    pub dropped: u64,
}

#[derive(Debug, Clone)]
pub struct ArrivalTiming {
    /// Clock seconds per wall second (thresholds below are wall time).
    rate: f64,
    /// Configured capture-to-arrival latency, clock seconds.
    latency: Option<f64>,
    /// Recent grab durations (return - start), clock seconds.
    durations: VecDeque<f64>,
    /// Recent grab returns, clock seconds.
    arrivals: VecDeque<f64>,
    last_waited_arrival: Option<f64>,
    /// Frames grabbed since the last waited-for one (drained from a backlog, or this one).
    since_waited: u64,
    /// Lower bound on the newest frame's arrival.
    arrival_bound: Option<f64>,
}

impl ArrivalTiming {
    pub fn new(rate: f64, latency: Option<f64>) -> ArrivalTiming {
        ArrivalTiming {
            rate,
            latency,
            durations: VecDeque::with_capacity(WINDOW),
            arrivals: VecDeque::with_capacity(WINDOW),
            last_waited_arrival: None,
            since_waited: 0,
            arrival_bound: None,
        }
    }

    /// The frame period as delivered: the time the remembered grabs span over their count, clock
    /// seconds. Frames that come in bursts (a source or a network that bunches them, a backlog drained
    /// after a stall) count as the frames they are.
    pub fn period(&self) -> Option<f64> {
        let n = self.arrivals.len();
        if n < WARMUP_GRABS {
            return None;
        }
        let span = self.arrivals.back()? - self.arrivals.front()?;
        (span > 0.0).then(|| span / (n - 1) as f64)
    }

    /// Frames per wall second.
    pub fn fps(&self) -> Option<f64> {
        self.period().map(|p| self.rate / p)
    }

    /// A frame whose grab started at `started` and returned at `arrived` (clock seconds). `kernel`: a
    /// capture time the device itself gave, used as it is.
    pub fn frame(&mut self, started: f64, arrived: f64, kernel: Option<f64>) -> Stamp {
        self.since_waited += 1;
        let duration = arrived - started;
        // Decoding alone takes about the shortest grab seen (a queued frame's): a grab clearly longer
        // than that waited for its frame's bytes.
        let decode = self.durations.iter().copied().fold(f64::INFINITY, f64::min);
        let margin = (0.002 * self.rate).max(0.1 * self.period().unwrap_or(0.0));
        let waited = self.durations.len() >= WARMUP_GRABS && duration > decode + margin;
        // The frames of the warm-up (a burst of what the source buffered while it was opened) would
        // make the period look shorter than it is.
        if self.durations.len() >= WARMUP_GRABS {
            if self.arrivals.len() == WINDOW {
                self.arrivals.pop_front();
            }
            self.arrivals.push_back(arrived);
        }
        if self.durations.len() == WINDOW {
            self.durations.pop_front();
        }
        self.durations.push_back(duration);
        let mut dropped = 0;
        if waited {
            // Its last bytes came after the grab started, and no later than decoding before the
            // return: at the latest twice the shortest decode (a busy core decodes slower) plus the
            // margin before it.
            let bound = started.max(arrived - 2.0 * decode - margin);
            self.arrival_bound = Some(self.arrival_bound.map_or(bound, |b| b.max(bound)));
            // The source sent about interval / period frames since the last waited one; those not
            // grabbed (queued ones drained after a stall count as grabbed) were lost on the way.
            if let (Some(last), Some(p)) = (self.last_waited_arrival, self.period()) {
                dropped = (((arrived - last) / p).round() as u64).saturating_sub(self.since_waited);
            }
            self.last_waited_arrival = Some(arrived);
            self.since_waited = 0;
        }
        let time = match (kernel, self.period(), self.arrival_bound) {
            (Some(t), _, _) => Some(t),
            (None, Some(period), Some(bound)) => Some(bound - self.latency.unwrap_or(period)),
            _ => None,
        };
        Stamp { time, dropped }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A source producing a frame every `period` from t = 0, decoded in `decode`, read by a grabber that
    /// is busy (not grabbing) during `stalls`: the (started, arrived) of each grab and the true capture
    /// time of the frame it returned (frames arrive `transport` after capture).
    fn grabs(
        period: f64,
        decode: f64,
        transport: f64,
        stalls: &[(f64, f64)],
        until: f64,
    ) -> Vec<(f64, f64, f64)> {
        let mut out = Vec::new();
        let mut t = 0.0;
        let mut next = 0usize;
        while t < until {
            if let Some(&(from, to)) = stalls.iter().find(|(from, to)| t >= *from && t < *to) {
                let _ = from;
                t = to;
            }
            let captured = next as f64 * period;
            let arrives = captured + transport;
            let started = t;
            let arrived = started.max(arrives) + decode;
            out.push((started, arrived, captured));
            next += 1;
            t = arrived + 0.0005;
        }
        out
    }

    #[test]
    fn no_stamp_is_later_than_the_capture_even_after_a_stall() {
        for (period, decode) in [(0.05, 0.003), (1.0 / 30.0, 0.006), (0.05, 0.012)] {
            let mut timing = ArrivalTiming::new(1.0, None);
            let mut stamped = 0;
            for (started, arrived, captured) in grabs(period, decode, 0.004, &[(2.0, 3.7), (5.1, 5.3)], 8.0) {
                if let Some(t) = timing.frame(started, arrived, None).time {
                    stamped += 1;
                    assert!(
                        t <= captured + 1e-9,
                        "period {period}: frame captured at {captured:.4} stamped {t:.4} (grab {started:.4}..{arrived:.4})"
                    );
                }
            }
            assert!(
                stamped > (8.0 / period) as usize / 2,
                "most frames are stamped: {stamped}"
            );
            let fps = timing.fps().unwrap();
            assert!((fps - 1.0 / period).abs() < 0.05 / period, "fps {fps}");
        }
    }

    #[test]
    fn a_backlog_after_a_stall_keeps_the_stamp_of_the_last_waited_frame() {
        let mut timing = ArrivalTiming::new(1.0, None);
        let mut last = None;
        for (started, arrived, captured) in grabs(0.05, 0.003, 0.002, &[(2.0, 3.0)], 3.4) {
            let s = timing.frame(started, arrived, None);
            if started >= 3.0 && arrived < 3.06 {
                // Draining 20 queued frames: none claims to be newer than before the stall.
                assert!(
                    s.time.zip(last).is_some_and(|(t, l)| t <= l),
                    "frame captured at {captured} while draining stamped {:?}, before the stall {last:?}",
                    s.time
                );
            }
            if started < 2.0 {
                last = s.time;
            }
        }
        assert!(last.is_some());
        // The frames drained after the stall arrived: none counts as dropped.
        let mut timing = ArrivalTiming::new(1.0, None);
        let dropped: u64 = grabs(0.05, 0.003, 0.002, &[(2.0, 3.0)], 4.0)
            .into_iter()
            .map(|(started, arrived, _)| timing.frame(started, arrived, None).dropped)
            .sum();
        assert_eq!(dropped, 0);
    }

    #[test]
    fn warm_up_frames_are_not_stamped_and_gaps_count_as_dropped() {
        let mut timing = ArrivalTiming::new(1.0, Some(0.0));
        // Four queued frames at open, then one every 50 ms, with frame 40 missing.
        let mut t = 0.0;
        for _ in 0..4 {
            assert_eq!(timing.frame(t, t + 0.003, None).time, None);
            t += 0.0035;
        }
        let mut dropped = 0;
        for k in 1..60 {
            if k == 40 {
                continue;
            }
            let arrives = k as f64 * 0.05;
            let s = timing.frame(t, arrives + 0.003, None);
            dropped += s.dropped;
            if k > 16 {
                // Latency 0: the arrival's bound, between the grab's start and the true arrival.
                let stamp = s.time.expect("stamped");
                assert!(
                    stamp >= t && stamp <= arrives + 1e-12,
                    "{stamp} for {t}..{arrives}"
                );
                assert!(
                    arrives - stamp < 0.01,
                    "{stamp} for a frame arriving at {arrives}"
                );
            }
            t = arrives + 0.0035;
        }
        assert_eq!(dropped, 1);
    }

    #[test]
    fn a_device_timestamp_is_used_as_it_is() {
        let mut timing = ArrivalTiming::new(1.0, None);
        assert_eq!(timing.frame(1.0, 1.01, Some(0.97)).time, Some(0.97));
    }
}
