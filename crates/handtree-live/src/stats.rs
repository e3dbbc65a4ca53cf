//! Speed of the live path: frames per second over the last second, and the time of each stage
//! per frame (read, localise, infer, send), as medians over the last frames.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Milliseconds one frame spent in each stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StageTimes {
    /// Reading (and decoding) the frame.
    pub read_ms: f64,
    /// The hand's centre: the tracker's estimate and the centre network's refinement.
    pub localise_ms: f64,
    /// The crop and the pose network.
    pub infer_ms: f64,
    /// Encoding the frame for the page and handing it to the viewers.
    pub send_ms: f64,
    /// From the frame's arrival to its hand-over (every stage).
    pub total_ms: f64,
}

/// Frames kept for the medians.
const WINDOW: usize = 120;

/// Rolling statistics of the frames handled.
#[derive(Debug, Default)]
pub struct Rolling {
    times: VecDeque<StageTimes>,
    stamps: VecDeque<Instant>,
}

impl Rolling {
    /// Records a frame handed over now.
    pub fn push(&mut self, t: StageTimes) {
        if self.times.len() == WINDOW {
            self.times.pop_front();
        }
        self.times.push_back(t);
        let now = Instant::now();
        self.stamps.push_back(now);
        while self.stamps.front().is_some_and(|&s| now - s > Duration::from_secs(1)) {
            self.stamps.pop_front();
        }
    }

    /// Frames handed over in the last second.
    pub fn fps(&self) -> f64 {
        match (self.stamps.front(), self.stamps.back()) {
            (Some(&first), Some(&last)) if self.stamps.len() > 1 => {
                (self.stamps.len() - 1) as f64 / (last - first).as_secs_f64().max(1e-9)
            }
            _ => 0.0,
        }
    }

    /// The median time of each stage over the last frames.
    pub fn medians(&self) -> StageTimes {
        median_times(self.times.iter())
    }
}

/// The median of each stage over `times` (zeros for none).
fn median_times<'a>(times: impl Iterator<Item = &'a StageTimes>) -> StageTimes {
    let times: Vec<&StageTimes> = times.collect();
    let median = |f: fn(&StageTimes) -> f64| {
        let mut v: Vec<f64> = times.iter().map(|t| f(t)).collect();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    StageTimes {
        read_ms: median(|t| t.read_ms),
        localise_ms: median(|t| t.localise_ms),
        infer_ms: median(|t| t.infer_ms),
        send_ms: median(|t| t.send_ms),
        total_ms: median(|t| t.total_ms),
    }
}

/// Bins per stage of [`SessionTimes`]: 1 % wide from [`LOWEST_MS`] to 10^5 ms.
const BINS: usize = 1852;
/// The lowest time binned apart (ms); anything below it shares the first bin.
const LOWEST_MS: f64 = 1e-3;
/// Ratio between neighbouring bins' edges.
const BIN_RATIO: f64 = 1.01;

/// The session's per-stage medians and its longest gap between frames, in memory that does
/// not grow with the session: a histogram of 1 %-wide bins per stage (a median within 0.5 %
/// of the exact one), where keeping every frame's times would grow 40 bytes a frame, for as
/// long as a session runs.
pub struct SessionTimes {
    bins: Box<[[u32; BINS]; 5]>,
    last: Option<Instant>,
    longest_gap: Duration,
}

impl Default for SessionTimes {
    fn default() -> Self {
        Self { bins: Box::new([[0; BINS]; 5]), last: None, longest_gap: Duration::ZERO }
    }
}

impl SessionTimes {
    /// Records a frame handed over at `at` that took `t`.
    pub fn push(&mut self, t: &StageTimes, at: Instant) {
        let values = [t.read_ms, t.localise_ms, t.infer_ms, t.send_ms, t.total_ms];
        for (bins, ms) in self.bins.iter_mut().zip(values) {
            let bin = bins.get_mut(Self::bin_of(ms)).expect("bin in range");
            *bin = bin.saturating_add(1);
        }
        if let Some(last) = self.last {
            self.longest_gap = self.longest_gap.max(at.saturating_duration_since(last));
        }
        self.last = Some(at);
    }

    fn bin_of(ms: f64) -> usize {
        if ms.is_nan() || ms <= LOWEST_MS {
            return 0;
        }
        (((ms / LOWEST_MS).ln() / BIN_RATIO.ln()) as usize + 1).min(BINS - 1)
    }

    /// The middle of bin `b` (ms): the geometric mean of its edges.
    fn value_of(b: usize) -> f64 {
        if b == 0 { 0.0 } else { LOWEST_MS * BIN_RATIO.powf(b as f64 - 0.5) }
    }

    /// The median of each stage over the session (zeros before the first frame).
    pub fn medians(&self) -> StageTimes {
        let median = |bins: &[u32; BINS]| {
            let total: u64 = bins.iter().map(|&c| c as u64).sum();
            let mut seen = 0u64;
            for (b, &c) in bins.iter().enumerate() {
                seen += c as u64;
                if total > 0 && 2 * seen > total {
                    return Self::value_of(b);
                }
            }
            0.0
        };
        let [read_ms, localise_ms, infer_ms, send_ms, total_ms] =
            [0, 1, 2, 3, 4].map(|k| median(&self.bins[k]));
        StageTimes { read_ms, localise_ms, infer_ms, send_ms, total_ms }
    }

    /// The longest time between two consecutive frames handed over (ms): the session's worst stall.
    pub fn longest_gap_ms(&self) -> f64 {
        self.longest_gap.as_secs_f64() * 1e3
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn session_medians_hold_to_half_a_percent_in_fixed_memory() {
        let mut s = SessionTimes::default();
        let t0 = Instant::now();
        let mut exact = Vec::new();
        for k in 0..10_001u64 {
            // A skewed spread over five decades, and a zero stage.
            let ms = 0.01 * 1.002f64.powi((k * 7919 % 10_001) as i32);
            exact.push(ms);
            // Frames 33 ms apart, but 250 ms between frames 5000 and 5001.
            s.push(
                &StageTimes { infer_ms: ms, total_ms: ms + 1.0, ..StageTimes::default() },
                t0 + Duration::from_millis(k * 33 + if k > 5000 { 217 } else { 0 }),
            );
        }
        exact.sort_by(f64::total_cmp);
        let m = s.medians();
        let want = exact[exact.len() / 2];
        assert!((m.infer_ms / want - 1.0).abs() < 0.005, "{} vs {want}", m.infer_ms);
        assert!((m.total_ms / (want + 1.0) - 1.0).abs() < 0.005);
        assert_eq!(m.read_ms, 0.0);
        assert!((s.longest_gap_ms() - 250.0).abs() < 1e-6, "{}", s.longest_gap_ms());
        assert_eq!(std::mem::size_of_val(&*s.bins), 5 * BINS * 4);
        // Beyond the bins' range: held in the last bin, never out of bounds.
        s.push(&StageTimes { infer_ms: 1e9, ..StageTimes::default() }, t0);
        assert!(SessionTimes::bin_of(f64::NAN) == 0 && SessionTimes::bin_of(1e300) == BINS - 1);
    }

    #[test]
    fn medians_and_rate() {
        let mut r = Rolling::default();
        assert_eq!(r.fps(), 0.0);
        for k in 0..5 {
            r.push(StageTimes { infer_ms: k as f64, ..StageTimes::default() });
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(r.medians().infer_ms, 2.0);
        let fps = r.fps();
        assert!((20.0..110.0).contains(&fps), "{fps}");
    }
}
