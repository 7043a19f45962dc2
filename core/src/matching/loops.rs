//! Loop closures: pairs of frames more than twice the matching interval apart that see the same side
//! of the object again (a turn that comes back). Neighbouring pairs only chain each frame to the last
//! few, so progressive training's rotation drift adds up along the scan; a pair that ties a late
//! frame to an early one bounds it (on the 100-frame occluded can, frames 85-99 see what frames 0-10
//! saw, 30-40 degrees apart, with 100-380 SIFT matches).
//!
//! Every such pair is probed cheaply first (a sample of the later frame's descriptors against all of
//! the earlier frame's); each frame's best-probing earlier partners are then matched in full and go
//! through the same checks as every other pair, with a higher bar: a wrong loop closure pulls the
//! whole trajectory.

use super::{MatchFrame, Matcher};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Clone, Copy)]
pub struct LoopConfig {
    /// Descriptors of the later frame the probe tries against the earlier one.
    pub probe: usize,
    /// Probe matches (out of `probe`) a pair needs to be matched in full.
    pub probe_min: usize,
    /// Earlier partners per frame matched in full (the best probes).
    pub per_frame: usize,
    /// Matches after the checks that a loop pair needs to be kept.
    pub min_matches: usize,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self { probe: 64, probe_min: 6, per_frame: 6, min_matches: 30 }
    }
}

/// Candidate loop pairs (a, b), a + 2 interval < b: for each frame b, up to `per_frame` earlier frames
/// whose probe found the most matches (at least `probe_min`), spread out. Empty when the matcher
/// cannot probe, or once `cancel` is set. Frames just past the interval are still on the same stretch of the turn: a loop
/// closure is worth its risk (a wrong one pulls the trajectory) where it ties frames far apart, and
/// on the 100-frame occluded sugar box pairs 11-14 frames apart changed its early frames' training for
/// the worse.
pub fn candidates(
    frames: &[MatchFrame],
    matcher: &dyn Matcher,
    interval: usize,
    config: &LoopConfig,
    cancel: &AtomicBool,
) -> Vec<(usize, usize)> {
    let n = frames.len();
    let per_frame: Vec<Vec<(usize, usize)>> = (0..n)
        .into_par_iter()
        .map(|b| {
            if cancel.load(Ordering::Relaxed) {
                return Vec::new();
            }
            let mut scored: Vec<(usize, usize)> = (0..b.saturating_sub(2 * interval))
                .filter_map(|a| matcher.probe(&frames[a], &frames[b], config.probe).map(|s| (s, a)))
                .filter(|&(s, _)| s >= config.probe_min)
                .collect();
            // Best first (among equals the earlier frame: the longer loop), each at least `interval`
            // from those taken: the best probes are neighbours of one another, and partners spread
            // over the scan tie it at more places.
            scored.sort_unstable_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));
            let mut taken: Vec<usize> = Vec::new();
            for (_, a) in scored {
                if taken.len() == config.per_frame {
                    break;
                }
                if taken.iter().all(|&t| t.abs_diff(a) >= interval) {
                    taken.push(a);
                }
            }
            taken.into_iter().map(|a| (a, b)).collect()
        })
        .collect();
    per_frame.into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matching::{Match, MatchError};

    /// Probes return a score from a table (frames that see the same side score high).
    struct Table(fn(usize, usize) -> Option<usize>);

    impl Matcher for Table {
        fn name(&self) -> String {
            "table".into()
        }
        fn match_pair(&self, _a: &MatchFrame, _b: &MatchFrame) -> Result<Vec<Match>, MatchError> {
            Ok(Vec::new())
        }
        fn probe(&self, a: &MatchFrame, b: &MatchFrame, _sample: usize) -> Option<usize> {
            (self.0)(a.index, b.index)
        }
    }

    fn frames(n: usize) -> Vec<MatchFrame> {
        let rgb = image::RgbImage::new(4, 4);
        let mask = image::GrayImage::from_pixel(4, 4, image::Luma([255]));
        (0..n).map(|i| MatchFrame::from_rgb(i, &rgb, &mask)).collect()
    }

    #[test]
    fn partners_are_distant_the_best_probes_and_spread_out() {
        // Frame 40 sees again what frames 0-6 saw (best at 3), and less well what 12-14 saw.
        let table = Table(|a, b| {
            Some(match (a, b) {
                (0..=6, 40) => 30 - a.abs_diff(3),
                (12..=14, 40) => 10,
                (a, b) if b - a == 21 => 20, // just past twice the interval: also probed
                _ => 2,
            })
        });
        let config = LoopConfig { probe: 64, probe_min: 6, per_frame: 3, min_matches: 30 };
        let pairs = candidates(&frames(41), &table, 10, &config, &AtomicBool::new(false));
        assert!(pairs.iter().all(|&(a, b)| b > a + 20), "{pairs:?}");
        let of_40: Vec<usize> = pairs.iter().filter(|p| p.1 == 40).map(|p| p.0).collect();
        // The best (3), then the best at least 10 from it (19, 21 before it: 20), then the earliest
        // of 12-14 would be next, but all are within 10 of 3 or 19: only two.
        assert_eq!(of_40, vec![3, 19]);
        // Frames with nothing above probe_min get no partner beyond the 21-apart one.
        assert_eq!(pairs.iter().filter(|p| p.1 == 35).map(|p| p.0).collect::<Vec<_>>(), vec![14]);
        assert!(pairs.iter().all(|p| p.0 + 21 == p.1 || p.1 == 40), "{pairs:?}");
    }

    #[test]
    fn the_loop_flag_is_written_only_where_set_and_older_files_read_without_it() {
        use crate::matching::PairMatches;
        let plain = PairMatches { a: 0, b: 1, matches: Vec::new(), loop_closure: false };
        let text = serde_json::to_string(&plain).expect("json");
        assert!(!text.contains("loop_closure"), "{text}");
        let older: PairMatches = serde_json::from_str(r#"{"a":0,"b":1,"matches":[]}"#).expect("older file");
        assert_eq!(older, plain);
        let closing = PairMatches { loop_closure: true, b: 40, ..plain };
        let back: PairMatches = serde_json::from_str(&serde_json::to_string(&closing).expect("json")).expect("read");
        assert!(back.loop_closure);
    }

    #[test]
    fn a_matcher_that_cannot_probe_gives_no_loop_pairs() {
        let table = Table(|_, _| None);
        assert!(candidates(&frames(30), &table, 10, &LoopConfig::default(), &AtomicBool::new(false)).is_empty());
    }
}
