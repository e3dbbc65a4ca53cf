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
pub fn median_times<'a>(times: impl Iterator<Item = &'a StageTimes>) -> StageTimes {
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

#[cfg(test)]
mod tests {
    use super::*;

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
