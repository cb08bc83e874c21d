//! The lowest-energy arrangement an annealing run has visited, kept without copying the
//! whole field on every new best.
//!
//! A cold anneal reaches a new best on a large share of its accepted moves; copying the
//! field each time is O(w·h) per move, which made a 300×300 tile quadratic (issue 14). Here
//! the best state is implicit, "the current state with the moves since undone", and a
//! snapshot is taken only when that journal grows past w·h entries, so the cost per accepted
//! move is O(1) amortised. The result is exactly the state a copy-on-every-best would keep.

use crate::types::SlopeField;

/// A move the annealer applied, as far as undoing it needs.
#[derive(Clone, Copy, Debug)]
pub(super) enum Move {
    Swap(u32, u32),
    Rows(u32, u32),
    Cols(u32, u32),
}

fn undo(field: &mut SlopeField, mv: Move) {
    let w = field.w;
    match mv {
        Move::Swap(a, b) => {
            field.p.swap(a as usize, b as usize);
            field.q.swap(a as usize, b as usize);
        }
        Move::Rows(a, b) => {
            for x in 0..w {
                field.p.swap(a as usize * w + x, b as usize * w + x);
                field.q.swap(a as usize * w + x, b as usize * w + x);
            }
        }
        Move::Cols(a, b) => {
            for y in 0..field.h {
                field.p.swap(y * w + a as usize, y * w + b as usize);
                field.q.swap(y * w + a as usize, y * w + b as usize);
            }
        }
    }
}

/// Tracks the lowest energy seen and enough to rebuild its field.
pub(super) struct BestTracker {
    pub(super) best_e: f64,
    /// Explicit copy of the best field, when the journal got too long to keep.
    snapshot: Option<SlopeField>,
    /// Moves applied since the best state (only while there is no snapshot).
    since: Vec<Move>,
    limit: usize,
}

impl BestTracker {
    pub(super) fn new(e: f64, n: usize) -> Self {
        BestTracker {
            best_e: e,
            snapshot: None,
            since: Vec::new(),
            limit: n.max(64),
        }
    }

    /// Record an accepted move, applied to `current` already, whose energy is now `e`.
    pub(super) fn accepted(&mut self, current: &SlopeField, mv: Move, e: f64) {
        if e < self.best_e {
            self.best_e = e;
            self.snapshot = None;
            self.since.clear();
            return;
        }
        if self.snapshot.is_some() {
            return;
        }
        self.since.push(mv);
        if self.since.len() > self.limit {
            self.snapshot = Some(self.rebuild(current));
            self.since.clear();
        }
    }

    fn rebuild(&self, current: &SlopeField) -> SlopeField {
        let mut f = current.clone();
        for &mv in self.since.iter().rev() {
            undo(&mut f, mv);
        }
        f
    }

    /// The best field visited.
    pub(super) fn into_best(self, current: SlopeField) -> SlopeField {
        match self.snapshot {
            Some(s) => s,
            None => {
                let mut f = current;
                for &mv in self.since.iter().rev() {
                    undo(&mut f, mv);
                }
                f
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// Against the copy-on-every-best it replaces, over random walks that cross the journal
    /// limit many times (small limit: n = 12 on a 4×3 grid).
    #[test]
    fn keeps_exactly_the_state_a_copy_would_keep() {
        for seed in 0..20u64 {
            let mut rng = Pcg64::seed_from_u64(seed);
            let (w, h) = (4usize, 3usize);
            let mut cur = SlopeField {
                w,
                h,
                p: (0..12).map(|i| i as f64).collect(),
                q: (0..12).map(|i| -(i as f64) * 0.5).collect(),
            };
            let mut e = 0.0;
            let mut tracker = BestTracker::new(e, 1);
            let mut copy = cur.clone();
            let mut copy_e = e;
            for _ in 0..2000 {
                let mv = match rng.gen_range(0..3) {
                    0 => Move::Swap(rng.gen_range(0..12), rng.gen_range(0..12)),
                    1 => Move::Rows(rng.gen_range(0..3), rng.gen_range(0..3)),
                    _ => Move::Cols(rng.gen_range(0..4), rng.gen_range(0..4)),
                };
                undo(&mut cur, mv); // every move is its own inverse
                e += rng.gen_range(-1.0..1.05);
                tracker.accepted(&cur, mv, e);
                if e < copy_e {
                    copy_e = e;
                    copy.clone_from(&cur);
                }
            }
            assert_eq!(tracker.best_e, copy_e);
            assert_eq!(tracker.into_best(cur), copy, "seed {seed}");
        }
    }
}
