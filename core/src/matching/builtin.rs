//! The built-in matcher: SIFT matches (wide baseline, survive occlusion) together with feature tracks
//! (dense, sub-pixel, short baseline). `match_scan` verifies their union on the epipolar geometry.

use super::sift::{SiftMatcher, SiftMatcherConfig};
use super::tracks::{TrackConfig, track_matches};
use super::{Match, MatchError, MatchFrame, Matcher};
use std::collections::HashMap;

#[derive(Debug, Default)]
pub struct BuiltinMatcher {
    sift: SiftMatcher,
    tracks: TrackConfig,
    /// Tracks are followed this many frames.
    interval: usize,
    tracked: HashMap<(usize, usize), Vec<Match>>,
}

impl BuiltinMatcher {
    pub fn new(interval: usize) -> Self {
        Self {
            sift: SiftMatcher::new(SiftMatcherConfig::default()),
            tracks: TrackConfig::default(),
            interval,
            tracked: HashMap::new(),
        }
    }
}

impl Matcher for BuiltinMatcher {
    fn name(&self) -> String {
        "builtin (sift + klt tracks)".into()
    }

    fn prepare(&mut self, frames: &[MatchFrame]) -> Result<(), MatchError> {
        self.sift.prepare(frames)?;
        self.tracked = track_matches(frames, self.interval, &self.tracks)?;
        Ok(())
    }

    fn match_pair(&self, a: &MatchFrame, b: &MatchFrame) -> Result<Vec<Match>, MatchError> {
        let mut out = self.tracked.get(&(a.index, b.index)).cloned().unwrap_or_default();
        // A SIFT match that repeats a track's (within a pixel) adds nothing.
        let close = |m: &Match, n: &Match| (m.a[0] - n.a[0]).abs() < 1.0 && (m.a[1] - n.a[1]).abs() < 1.0;
        let tracked = out.len();
        for m in self.sift.match_pair(a, b)? {
            if !out[..tracked].iter().any(|n| close(&m, n)) {
                out.push(m);
            }
        }
        Ok(out)
    }

    fn probe(&self, a: &MatchFrame, b: &MatchFrame, sample: usize) -> Option<usize> {
        self.sift.probe(a, b, sample)
    }
}
