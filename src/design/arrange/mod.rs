//! Arrangement of the slope samples on the cyclic w×h facet grid by simulated annealing over
//! swaps (paper §3.3 eq. 1–4, with DESIGN.md "arrange"'s corrected formulas).
//!
//! E = (C + V)/(w·h)² + I/(w+h)⁴ with
//! C_x = ¼ Σ (q(x+1,y) − q(x,y))², C_y = ¼ Σ (p(x,y+1) − p(x,y))²,
//! I_x = Σ_y (Σ_x p)², I_y = Σ_x (Σ_y q)², V = w_V·(#{p(x+1,y) > p(x,y)} + #{q(x,y+1) > q(x,y)}).
//! A swap touches ≤ 8 edges and ≤ 2 row + 2 column sums, so ΔE is O(1) ([`delta_energy`]).
//!
//! Search strategy (all measured on the 30×30 spiral, see `tune_schedules`): start from an
//! ordered "dome" (p decreasing along rows, q along columns: valleys only at the seams) and
//! anneal *cold*, so the closure terms get repaired without losing most of that order;
//! proposals mix uniform partners, slope-space neighbours (kiddo k-d tree) and 2 % whole
//! row/column swaps (O(w) ΔE, [`delta_energy_lines`]); the best of `restarts` runs is
//! finished by exhaustive greedy descent. From a random start the same budget reaches
//! about 1.5× higher E and twice the valleys.

mod best;
mod blocks;
mod domes;
mod energy;
pub mod tool_energy;

use best::{BestTracker, Move};
pub use domes::{anneal_within_depth, domes_for_depth, Candidate};
pub use energy::{delta_energy, delta_energy_lines, energies, ArrangeState, Energies, Weights};
use energy::{delta_lines, delta_parts};
pub use tool_energy::{ToolSection, ToolTerm};

use crate::types::{Cancelled, Progress, Samples, SlopeField, TracePoint};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicU64, Ordering};

/// Annealing schedule. Temperatures are *relative*: multiples of the mean |ΔE| of random
/// swaps on the starting arrangement, so one default fits any grid size and slope spread
/// (E scales with both). Every restart starts from the ordered "dome" arrangement (see
/// `sorted_start`) and anneals cold; restarts differ in their random proposals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Schedule {
    /// Proposals per restart = sweeps · w · h up to 900 facets (see [`Schedule::proposals`]).
    pub sweeps: u32,
    pub t_start: f64,
    pub t_end: f64,
    /// Independent annealing runs (different proposal streams); the lowest E wins.
    pub restarts: u32,
    /// Finish with greedy descent (all improving swaps until none is left).
    pub polish: bool,
    /// Fraction of proposals whose partner is one of the nearest samples in slope space
    /// (small, well-targeted moves); the rest pick a uniform random partner.
    pub neighbour_bias: f64,
    /// Recompute E from scratch every 1000 accepted moves and record the largest relative
    /// drift from the incremental value ([`Annealed::max_rel_drift`]). Always on in debug
    /// builds; tests switch it on in release builds too.
    pub check_drift: bool,
    /// Domes per side of the ordered start (1: the single dome; k: k×k smaller domes, each
    /// with a share of every slope, about 1/k as deep — how `max_depth` is met, issue 12).
    pub domes: u32,
    /// The tool term the temperature scale is probed with, when the energy has one (`None`:
    /// the energy's own). The temperatures were tuned on the spiral's 1.016 mm facets
    /// ([`TEMPERATURE_FACET_MM`]); a whole tile's energy prices the tool on its real facets
    /// (the blocks of a large tile price it as on these, `blocks`), but a V strip is the
    /// tip's width, a fixed count times tip/facet, so on 0.254 mm facets it is 4× the share
    /// of the mean |ΔE| and a scale probed with it anneals C and V 4× hotter (issue 14: 31 %
    /// more valleys at 300×300 for the same strips and mis-cut width). The stage sets the
    /// same tool on [`TEMPERATURE_FACET_MM`] facets.
    pub temperature_tool: Option<ToolTerm>,
}

impl Schedule {
    /// `weights` with the tool term as on the facets the schedule was tuned on
    /// ([`Schedule::temperature_tool`]); a tool-blind energy stays tool-blind.
    pub(crate) fn tuned_weights(&self, weights: &Weights) -> Weights {
        Weights {
            tool: weights.tool.and(self.temperature_tool.or(weights.tool)),
            ..*weights
        }
    }
}

/// The facet size the schedule's temperatures were tuned on (the 30×30 spiral, mm).
pub const TEMPERATURE_FACET_MM: f64 = 1.016;

impl Default for Schedule {
    fn default() -> Self {
        Schedule {
            sweeps: 7_000,
            t_start: 0.007,
            t_end: 0.0014,
            restarts: 2,
            polish: true,
            neighbour_bias: 0.5,
            check_drift: false,
            domes: 1,
            temperature_tool: None,
        }
    }
}

/// A random arrangement: the samples shuffled onto the grid, row-major.
///
/// The samples should number w·h; extra ones are dropped and missing ones are zero slopes
/// (the caller sizes N = w·h, so this only guards against a mismatch).
pub fn random_arrangement(samples: &Samples, w: usize, h: usize, seed: u64) -> SlopeField {
    let n = w * h;
    let mut s: Vec<[f64; 2]> = samples.slopes.iter().take(n).copied().collect();
    s.resize(n, [0.0, 0.0]);
    let mut rng = Pcg64::seed_from_u64(seed);
    s.shuffle(&mut rng);
    SlopeField {
        w,
        h,
        p: s.iter().map(|x| x[0]).collect(),
        q: s.iter().map(|x| x[1]).collect(),
    }
}

/// Fraction of proposals that swap two whole rows or columns, on grids up to 30 facets a
/// side; see [`line_move_fraction`].
const LINE_MOVE_FRACTION: f64 = 0.02;

/// A line move costs O(side) against O(1) for a swap, so on larger grids the fraction falls
/// as 30/side: the facets moved per proposal (and the share of time) stay what they were on
/// the 30×30 tile it was tuned on, instead of line moves taking over a 300×300 run.
fn line_move_fraction(w: usize, h: usize) -> f64 {
    LINE_MOVE_FRACTION * (30.0 / w.max(h) as f64).min(1.0)
}

impl Schedule {
    /// Proposals of one restart on an n-facet grid: `sweeps · n · sweep_scale`, where the
    /// scale is 1 up to 900 facets and (900/n)^SWEEP_EXPONENT above.
    pub fn proposals(&self, n: usize) -> u64 {
        let scale = (TUNED_FACETS / n.max(1) as f64)
            .min(1.0)
            .powf(SWEEP_EXPONENT);
        (self.sweeps as f64 * n as f64 * scale).round() as u64
    }
}

/// The grid size the default schedule was tuned on (the 30×30 spiral).
const TUNED_FACETS: f64 = 900.0;
/// How the sweeps fall above 900 facets (see `scaling_quality` for the measurements).
const SWEEP_EXPONENT: f64 = 0.0;

/// Result of [`anneal`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Annealed {
    pub field: SlopeField,
    pub energies: Energies,
    /// Energy trace of the winning restart (≤ ~400 points), then the polish.
    pub trace: Vec<TracePoint>,
    pub proposals: u64,
    pub accepted: u64,
    /// Largest relative difference between the incremental E and a full recomputation
    /// (checked every 1000 accepted moves in debug builds or with `Schedule::check_drift`; else 0).
    pub max_rel_drift: f64,
}

/// Nearest samples in slope space for each sample (the biased-partner candidates).
fn slope_neighbours(field: &SlopeField, k: usize) -> Vec<Vec<u32>> {
    let n = field.p.len();
    let pts: Vec<[f64; 2]> = (0..n).map(|i| [field.p[i], field.q[i]]).collect();
    let tree: ImmutableKdTree<f64, 2> = ImmutableKdTree::new_from_slice(&pts);
    let qty = NonZeroUsize::new((k + 1).min(n).max(1)).expect("max(1) > 0");
    pts.par_iter()
        .enumerate()
        .map(|(i, x)| {
            tree.nearest_n::<SquaredEuclidean>(x, qty)
                .into_iter()
                .map(|nn| nn.item as u32)
                .filter(|&j| j as usize != i)
                .collect()
        })
        .collect()
}

/// Relative difference between the incremental and the full energy; a wrong incremental
/// valley count shows up as infinite drift.
fn debug_drift(field: &SlopeField, weights: &Weights, e: f64, v: i64) -> f64 {
    let full = energies(field, weights);
    if full.v_count as i64 != v {
        return f64::INFINITY;
    }
    (full.e - e).abs() / full.e.abs().max(1e-300)
}

struct Run {
    state: ArrangeState,
    e: f64,
    v: u64,
    trace: Vec<TracePoint>,
    proposals: u64,
    accepted: u64,
    drift: f64,
}

/// Simulated annealing (`restarts` runs from the ordered start, each with its own seeded
/// proposal stream; lowest E wins), then (optionally) greedy polish of the best.
/// Deterministic from `seed`. The samples should number w·h (see [`random_arrangement`]).
/// Tiles of two or more 30×30 blocks are arranged block by block (`blocks`, issue 14).
pub fn anneal(
    samples: &Samples,
    w: usize,
    h: usize,
    weights: &Weights,
    schedule: &Schedule,
    seed: u64,
    progress: &Progress,
) -> Result<Annealed, Cancelled> {
    if let Some(k) = blocks::plan(w, h, schedule.domes) {
        return blocks::anneal_blocks(samples, (w, h), k, weights, schedule, seed, progress);
    }
    let n = w * h;
    let restarts = schedule.restarts.max(1);
    let base = random_arrangement(samples, w, h, seed);
    if n < 2 {
        let en = energies(&base, weights);
        return Ok(Annealed {
            field: base,
            energies: en,
            trace: vec![],
            proposals: 0,
            accepted: 0,
            max_rel_drift: 0.0,
        });
    }
    // Sample identity = index in `base`; neighbour lists are over identities.
    let nbrs = slope_neighbours(&base, 12);
    // The restarts are independent (own seeded streams from the same start), so they run in
    // parallel; collected in restart order and compared in that order, the winner is the
    // same for any number of threads.
    let shared = SharedProgress {
        progress,
        done: (0..restarts).map(|_| AtomicU64::new(0)).collect(),
        total: (restarts as f64 * schedule.proposals(n) as f64).max(1.0),
        anneal_share: if schedule.polish { 0.85 } else { 1.0 },
    };
    let runs: Vec<Result<Run, Cancelled>> = (0..restarts)
        .into_par_iter()
        .map(|r| {
            let rseed = seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(r as u64 + 1));
            anneal_once(&base, &nbrs, weights, schedule, rseed, &shared, r as usize)
        })
        .collect();
    let mut best: Option<Run> = None;
    for run in runs {
        let run = run?;
        if best.as_ref().is_none_or(|b| run.e < b.e) {
            best = Some(run);
        }
    }
    let mut run = best.expect("restarts ≥ 1");
    if schedule.polish {
        polish(&mut run, weights, progress)?;
    }
    (progress.report)(1.0);
    Ok(run.annealed(weights))
}

impl Run {
    /// The run's arrangement with its energies recomputed in full.
    fn annealed(self, weights: &Weights) -> Annealed {
        Annealed {
            energies: energies(&self.state.field, weights),
            field: self.state.field,
            trace: self.trace,
            proposals: self.proposals,
            accepted: self.accepted,
            max_rel_drift: self.drift,
        }
    }
}

/// Progress of restarts running side by side: each publishes its proposal count, and the
/// reported fraction is their sum over the total.
struct SharedProgress<'a, 'p> {
    progress: &'a Progress<'p>,
    done: Vec<AtomicU64>,
    total: f64,
    anneal_share: f64,
}

impl SharedProgress<'_, '_> {
    fn tick(&self, restart: usize, proposals: u64) -> Result<(), Cancelled> {
        if self.progress.cancelled() {
            return Err(Cancelled);
        }
        self.done[restart].store(proposals, Ordering::Relaxed);
        let sum: u64 = self.done.iter().map(|d| d.load(Ordering::Relaxed)).sum();
        (self.progress.report)(self.anneal_share * (sum as f64 / self.total).min(1.0));
        Ok(())
    }
}

fn anneal_once(
    base: &SlopeField,
    nbrs: &[Vec<u32>],
    weights: &Weights,
    schedule: &Schedule,
    seed: u64,
    shared: &SharedProgress,
    restart: usize,
) -> Result<Run, Cancelled> {
    let n = base.w * base.h;
    let mut rng = Pcg64::seed_from_u64(seed);
    // Start: the ordered "dome" permutation of sample identities onto positions; a cold
    // anneal then repairs row/column closure while keeping most of its valley-free order
    // (far lower E than hot annealing from a random start, measured in `tune_schedules`).
    let mut id_at: Vec<u32> = domes::sorted_start(base, schedule.domes);
    let mut pos = vec![0u32; n];
    for (k, &id) in id_at.iter().enumerate() {
        pos[id as usize] = k as u32;
    }
    let field = SlopeField {
        w: base.w,
        h: base.h,
        p: id_at.iter().map(|&i| base.p[i as usize]).collect(),
        q: id_at.iter().map(|&i| base.q[i as usize]).collect(),
    };
    let mut state = ArrangeState::new(field);
    let en = energies(&state.field, weights);
    let (mut e, mut v) = (en.e, en.v_count as i64);
    // Temperature scale: mean |ΔE| of random swaps at the start (with the tool as on the
    // facets the schedule was tuned on, see `Schedule::temperature_tool`).
    let probe = schedule.tuned_weights(weights);
    let mut scale = 0.0;
    let probes = 1000;
    for _ in 0..probes {
        let a = rng.gen_range(0..n);
        let b = rng.gen_range(0..n);
        scale += delta_energy(&state, &probe, a, b).abs();
    }
    scale = (scale / probes as f64).max(1e-300);
    let total = schedule.proposals(n);
    let t0 = schedule.t_start * scale;
    let t1 = (schedule.t_end * scale).min(t0);
    let cool = if total > 0 {
        (t1 / t0).powf(1.0 / total as f64)
    } else {
        1.0
    };
    let mut t = t0;
    let trace_every = (total / 400).max(1);
    let mut trace = Vec::with_capacity(402);
    trace.push(TracePoint {
        proposals: 0,
        temperature: t,
        energy: e,
    });
    let bias = schedule.neighbour_bias.clamp(0.0, 1.0);
    let (ww, hh) = (base.w, base.h);
    let line_frac = line_move_fraction(ww, hh);
    let mut accepted = 0u64;
    let mut drift = 0.0f64;
    let mut best = BestTracker::new(e, n);
    // A full recomputation is O(n): check every max(1000, n) accepted moves, so the check
    // stays O(1) amortised on large tiles (and is unchanged up to 1000 facets).
    let drift_every = (n as u64).max(1000);
    for k in 0..total {
        if k % 4096 == 0 {
            shared.tick(restart, k)?;
        }
        if line_frac > 0.0 && rng.gen::<f64>() < line_frac {
            let rows = rng.gen::<bool>();
            let m = if rows { hh } else { ww };
            let (la, lb) = (rng.gen_range(0..m), rng.gen_range(0..m));
            if la != lb {
                let (dcv, dv) = delta_lines(&state, weights, rows, la, lb);
                let de = dcv * state.inv_wh2;
                if de <= 0.0 || rng.gen::<f64>() < (-de / t).exp() {
                    if rows {
                        state.swap_rows(la, lb);
                        for x in 0..ww {
                            id_at.swap(la * ww + x, lb * ww + x);
                            pos[id_at[la * ww + x] as usize] = (la * ww + x) as u32;
                            pos[id_at[lb * ww + x] as usize] = (lb * ww + x) as u32;
                        }
                    } else {
                        state.swap_cols(la, lb);
                        for y in 0..hh {
                            id_at.swap(y * ww + la, y * ww + lb);
                            pos[id_at[y * ww + la] as usize] = (y * ww + la) as u32;
                            pos[id_at[y * ww + lb] as usize] = (y * ww + lb) as u32;
                        }
                    }
                    e += de;
                    v += dv;
                    accepted += 1;
                    if (cfg!(debug_assertions) || schedule.check_drift)
                        && accepted.is_multiple_of(drift_every)
                    {
                        drift = drift.max(debug_drift(&state.field, weights, e, v));
                    }
                    let mv = if rows {
                        Move::Rows(la as u32, lb as u32)
                    } else {
                        Move::Cols(la as u32, lb as u32)
                    };
                    best.accepted(&state.field, mv, e);
                }
            }
            t *= cool;
            if (k + 1) % trace_every == 0 {
                trace.push(TracePoint {
                    proposals: k + 1,
                    temperature: t,
                    energy: e,
                });
            }
            continue;
        }
        let a = rng.gen_range(0..n);
        let b = if rng.gen::<f64>() < bias {
            let list = &nbrs[id_at[a] as usize];
            if list.is_empty() {
                rng.gen_range(0..n)
            } else {
                pos[list[rng.gen_range(0..list.len())] as usize] as usize
            }
        } else {
            rng.gen_range(0..n)
        };
        if a != b {
            let (dcv, di, dv) = delta_parts(&state, weights, a, b);
            let de = dcv * state.inv_wh2 + di * state.inv_s4;
            if de <= 0.0 || rng.gen::<f64>() < (-de / t).exp() {
                state.swap(a, b);
                id_at.swap(a, b);
                pos[id_at[a] as usize] = a as u32;
                pos[id_at[b] as usize] = b as u32;
                e += de;
                v += dv;
                accepted += 1;
                best.accepted(&state.field, Move::Swap(a as u32, b as u32), e);
                if (cfg!(debug_assertions) || schedule.check_drift)
                    && accepted.is_multiple_of(drift_every)
                {
                    drift = drift.max(debug_drift(&state.field, weights, e, v));
                }
            }
        }
        t *= cool;
        if (k + 1) % trace_every == 0 {
            trace.push(TracePoint {
                proposals: k + 1,
                temperature: t,
                energy: e,
            });
        }
    }
    // Keep the lowest state visited (annealing may wander up at the end of a hot schedule).
    let state = ArrangeState::new(best.into_best(state.field));
    let en = energies(&state.field, weights);
    Ok(Run {
        state,
        e: en.e,
        v: en.v_count,
        trace,
        proposals: total,
        accepted,
        drift,
    })
}

/// Greedy descent: apply every improving swap until a full pass finds none. Exhaustive over
/// all pairs for small grids (≤ 2500 facets), else over each facet's slope neighbours and a
/// few random partners.
fn polish(run: &mut Run, weights: &Weights, progress: &Progress) -> Result<(), Cancelled> {
    let n = run.state.field.p.len();
    let mut rng = Pcg64::seed_from_u64(0x5EED ^ n as u64);
    let mut e = run.e;
    let eps = 1e-15;
    let exhaustive = n <= 2500;
    for _pass in 0..50 {
        if progress.cancelled() {
            return Err(Cancelled);
        }
        let mut improved = false;
        for a in 0..n {
            if exhaustive {
                for b in a + 1..n {
                    let de = delta_energy(&run.state, weights, a, b);
                    if de < -eps * e.abs() {
                        run.state.swap(a, b);
                        e += de;
                        improved = true;
                    }
                }
            } else {
                for _ in 0..32 {
                    let b = rng.gen_range(0..n);
                    let de = delta_energy(&run.state, weights, a, b);
                    if de < -eps * e.abs() {
                        run.state.swap(a, b);
                        e += de;
                        improved = true;
                    }
                }
            }
            run.proposals += if exhaustive { (n - a - 1) as u64 } else { 32 };
        }
        if !improved {
            break;
        }
    }
    let en = energies(&run.state.field, weights);
    run.e = en.e;
    run.v = en.v_count;
    run.trace.push(TracePoint {
        proposals: run.proposals,
        temperature: 0.0,
        energy: en.e,
    });
    Ok(())
}

/// The greedy polish of [`anneal`], by the whole tile's `weights`, applied to an
/// arrangement made otherwise (blocks for `max_depth`, whose seams no block's energy saw).
pub(super) fn polish_arrangement(
    a: Annealed,
    weights: &Weights,
    progress: &Progress,
) -> Result<Annealed, Cancelled> {
    let en = energies(&a.field, weights);
    let mut run = Run {
        state: ArrangeState::new(a.field),
        e: en.e,
        v: en.v_count,
        trace: a.trace,
        proposals: a.proposals,
        accepted: a.accepted,
        drift: a.max_rel_drift,
    };
    polish(&mut run, weights, progress)?;
    Ok(run.annealed(weights))
}

/// The spiral's cone on facets of `mm`, at weight 0.3 (the tests' tool term).
#[cfg(test)]
pub(super) fn spiral_tool_term(mm: f64) -> ToolTerm {
    ToolTerm {
        weight: 0.3,
        wall_weight: 2.0,
        section: ToolSection::of(&crate::machining::bench::spiral_tool(), mm),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::no_progress;

    pub(super) fn random_samples(n: usize, seed: u64) -> Samples {
        let mut rng = Pcg64::seed_from_u64(seed);
        Samples {
            slopes: (0..n)
                .map(|_| [rng.gen_range(-0.3..0.3), rng.gen_range(-0.3..0.3)])
                .collect(),
        }
    }

    /// Independent edge-by-edge energy written from the DESIGN.md formulas with
    fn small_schedule() -> Schedule {
        // Hot enough that thousands of moves are accepted (exercises the drift check).
        Schedule {
            sweeps: 200,
            restarts: 2,
            t_start: 0.5,
            t_end: 0.005,
            check_drift: true,
            ..Schedule::default()
        }
    }

    #[test]
    fn anneal_is_deterministic_and_lowers_energy() {
        let s = random_samples(100, 5);
        let wts = Weights::default();
        let a = no_progress(|p| anneal(&s, 10, 10, &wts, &small_schedule(), 7, p)).unwrap();
        let b = no_progress(|p| anneal(&s, 10, 10, &wts, &small_schedule(), 7, p)).unwrap();
        assert_eq!(a, b);
        let c = no_progress(|p| anneal(&s, 10, 10, &wts, &small_schedule(), 8, p)).unwrap();
        assert_ne!(a.field, c.field);
        let r = energies(&random_arrangement(&s, 10, 10, 7), &wts);
        assert!(a.energies.e < 0.5 * r.e, "{} vs {}", a.energies.e, r.e);
        assert!(a.trace.len() <= 410 && a.trace.len() > 10);
        // The arrangement is a permutation of the samples.
        let mut got: Vec<[f64; 2]> = (0..100).map(|i| [a.field.p[i], a.field.q[i]]).collect();
        let mut want = s.slopes.clone();
        got.sort_by(|x, y| x[0].total_cmp(&y[0]).then(x[1].total_cmp(&y[1])));
        want.sort_by(|x, y| x[0].total_cmp(&y[0]).then(x[1].total_cmp(&y[1])));
        assert_eq!(got, want);
        assert!(
            a.max_rel_drift < 1e-9 && a.accepted >= 1000,
            "drift {} accepted {}",
            a.max_rel_drift,
            a.accepted
        );
    }

    #[test]
    fn anneal_can_be_cancelled() {
        let s = random_samples(100, 5);
        let flag = std::sync::atomic::AtomicBool::new(true);
        let sink = |_f: f64| {};
        let p = Progress {
            cancel: &flag,
            report: &sink,
        };
        let r = anneal(&s, 10, 10, &Weights::default(), &small_schedule(), 1, &p);
        assert_eq!(r, Err(Cancelled));
    }

    /// The temperature probe (issue 14): probing with the energy's own tool is the default
    /// exactly, and a 0.1 mm tip on 0.254 mm facets probed as on 1.016 mm facets anneals to
    /// fewer valleys than probed with its own strips (which heat C and V 4×), for no more
    /// mis-cut width.
    #[test]
    fn temperature_probe_on_tuned_facets() {
        let term = spiral_tool_term;
        let s = random_samples(24 * 24, 8);
        let wts = Weights {
            tool: Some(term(0.254)),
            ..Weights::default()
        };
        let sc = Schedule {
            sweeps: 400,
            restarts: 1,
            ..Schedule::default()
        };
        let run = |sc: &Schedule| no_progress(|p| anneal(&s, 24, 24, &wts, sc, 2, p)).unwrap();
        let own = run(&sc);
        let same = Schedule {
            temperature_tool: wts.tool,
            ..sc
        };
        assert_eq!(run(&same), own);
        let tuned = run(&Schedule {
            temperature_tool: Some(term(TEMPERATURE_FACET_MM)),
            ..sc
        });
        assert!(
            tuned.energies.v_count < own.energies.v_count,
            "{:?} vs {:?}",
            tuned.energies,
            own.energies
        );
        assert!(
            tuned.energies.t <= own.energies.t * 1.02,
            "{} vs {}",
            tuned.energies.t,
            own.energies.t
        );
    }

    fn spiral_samples() -> Samples {
        use crate::design::sample::{fixtures::spiral, sample, SampleParams};
        sample(&spiral(128), 900, &SampleParams::default(), 1)
            .unwrap()
            .samples
    }

    #[test]
    #[ignore]
    fn tune_schedules() {
        use crate::design::integrate::{integrate, surface_metrics, IntegrateMethod};
        let s0 = spiral_samples();
        let wts = Weights::default();
        let base = Schedule::default();
        for scale in [1.0, 1.5] {
            let s = Samples {
                slopes: s0
                    .slopes
                    .iter()
                    .map(|x| [x[0] * scale, x[1] * scale])
                    .collect(),
            };
            let rnd = surface_metrics(&integrate(
                &random_arrangement(&s, 30, 30, 1),
                1.0,
                IntegrateMethod::L1,
            ));
            println!(
                "slopes ×{scale}: random A_v {:.4} V {}",
                rnd.a_v, rnd.v_count
            );
            let configs = [base];

            for (sc, seed) in configs.iter().flat_map(|c| (1..4u64).map(move |k| (*c, k))) {
                let t = std::time::Instant::now();
                let a = no_progress(|p| anneal(&s, 30, 30, &wts, &sc, seed, p)).unwrap();
                let secs = t.elapsed().as_secs_f64();
                let sm = surface_metrics(&integrate(&a.field, 1.0, IntegrateMethod::L1));
                println!(
                    "{sc:?} seed {seed}: {secs:.2}s E {:.5e} C {:.4} V {} A_v {:.4}",
                    a.energies.e, a.energies.c, a.energies.v_count, sm.a_v
                );
            }
        }
    }

    #[test]
    #[ignore]
    fn spiral_goal_and_throughput() {
        use crate::design::integrate::{integrate, surface_metrics, IntegrateMethod};
        let s = spiral_samples();
        let wts = Weights::default();
        let rnd = random_arrangement(&s, 30, 30, 1);
        for m in [
            IntegrateMethod::Poisson,
            IntegrateMethod::LeastSquares,
            IntegrateMethod::L1,
        ] {
            let sm = surface_metrics(&integrate(&rnd, 1.0, m));
            println!("random {m:?}: A_v {:.4} V {}", sm.a_v, sm.v_count);
        }
        let t = std::time::Instant::now();
        let a = no_progress(|p| anneal(&s, 30, 30, &wts, &Schedule::default(), 1, p)).unwrap();
        let secs = t.elapsed().as_secs_f64();
        println!(
            "anneal: {secs:.2} s, {} proposals ({:.1} M/s), accepted {}, E {:.4e} C {:.4} I {:.4e} V {}",
            a.proposals,
            a.proposals as f64 / secs / 1e6,
            a.accepted,
            a.energies.e,
            a.energies.c,
            a.energies.i,
            a.energies.v_count
        );
        for m in [
            IntegrateMethod::Poisson,
            IntegrateMethod::LeastSquares,
            IntegrateMethod::L1,
        ] {
            let sm = surface_metrics(&integrate(&a.field, 1.0, m));
            println!(
                "annealed {m:?}: A_v {:.4} V {} valleys {} ",
                sm.a_v, sm.v_count, sm.valley_count
            );
        }
        let sm = surface_metrics(&integrate(&a.field, 1.0, IntegrateMethod::default()));
        assert!(sm.a_v < 0.0806 && sm.v_count < 418, "{sm:?}");
        // ΔE vs full recomputation speed.
        let mut st = ArrangeState::new(rnd.clone());
        let mut rng = Pcg64::seed_from_u64(3);
        let pairs: Vec<(usize, usize)> = (0..200_000)
            .map(|_| (rng.gen_range(0..900), rng.gen_range(0..900)))
            .collect();
        let t = std::time::Instant::now();
        let mut acc = 0.0;
        for &(a, b) in &pairs {
            acc += delta_energy(&st, &wts, a, b);
        }
        let d_time = t.elapsed().as_secs_f64() / pairs.len() as f64;
        let t = std::time::Instant::now();
        for &(a, b) in pairs.iter().take(2000) {
            let e0 = energies(&st.field, &wts).e;
            st.swap(a, b);
            acc += energies(&st.field, &wts).e - e0;
            st.swap(a, b);
        }
        let f_time = t.elapsed().as_secs_f64() / 2000.0;
        println!(
            "ΔE {:.1} ns, full recompute ×2 {:.1} ns, ratio {:.0}× ({acc:.3e})",
            d_time * 1e9,
            f_time * 1e9,
            f_time / d_time
        );
        assert!(f_time / d_time >= 50.0);
    }

    /// Per-facet quality of the spiral design against grid size and sweeps (issue 14):
    /// `cargo test --release --lib scaling_quality -- --ignored --nocapture`
    /// (GLINT_SCALE_SIDES="30,100" and GLINT_SCALE_SWEEPS="7000,2000" to choose).
    #[test]
    #[ignore]
    fn scaling_quality() {
        use crate::design::integrate::{integrate, surface_metrics, IntegrateMethod};
        use crate::design::sample::{fixtures::spiral, sample, SampleParams};
        let list = |var: &str, default: &str| -> Vec<usize> {
            std::env::var(var)
                .unwrap_or(default.into())
                .split(',')
                .filter_map(|x| x.trim().parse().ok())
                .collect()
        };
        // GLINT_SCALE_FACET_MM="1.016,0.254": tool-aware weights and schedule (the spiral's
        // 38° cone with a 0.1 mm tip, the default tool and wall weights) at these facet
        // sizes, one per side; else tool-blind.
        let facet_mm: Vec<f64> = std::env::var("GLINT_SCALE_FACET_MM")
            .unwrap_or_default()
            .split(',')
            .filter_map(|x| x.trim().parse().ok())
            .collect();
        let tool = crate::machining::bench::spiral_tool();
        let term = |mm: f64, weight: f64| ToolTerm {
            weight,
            wall_weight: 1.5, // project::convert::DEFAULT_W_WALL
            section: ToolSection::of(&tool, mm),
        };
        let mfd = spiral(256);
        for (k, side) in list("GLINT_SCALE_SIDES", "30,100").into_iter().enumerate() {
            let mm = facet_mm.get(k).copied();
            let weights = Weights {
                // project::convert::DEFAULT_W_TOOL
                tool: mm.map(|mm| term(mm, 0.3)),
                ..Weights::default()
            };
            let s = sample(&mfd, side * side, &SampleParams::default(), 1)
                .unwrap()
                .samples;
            for sweeps in list("GLINT_SCALE_SWEEPS", "7000,2000,700") {
                let sc = Schedule {
                    sweeps: sweeps as u32,
                    temperature_tool: mm.map(|_| term(TEMPERATURE_FACET_MM, 0.3)),
                    ..Schedule::default()
                };
                let t = std::time::Instant::now();
                let a = no_progress(|p| anneal(&s, side, side, &weights, &sc, 1, p)).unwrap();
                let secs = t.elapsed().as_secs_f64();
                let sm = surface_metrics(&integrate(&a.field, 1.0, IntegrateMethod::default()));
                let edges = (2 * side * side) as f64;
                // Strips: edges where the slope across turns from falling to rising (the
                // tip's flat strip); T: mis-cut width per edge of the tool on this run's
                // facets (on 1.016 mm ones when tool-blind).
                let f = &a.field;
                let strips = (0..side * side)
                    .map(|i| {
                        let (x, y) = (i % side, i / side);
                        let r = y * side + (x + 1) % side;
                        let u = ((y + 1) % side) * side + x;
                        u32::from(f.p[i] < 0.0 && f.p[r] > 0.0)
                            + u32::from(f.q[i] < 0.0 && f.q[u] > 0.0)
                    })
                    .sum::<u32>();
                let measure = Weights {
                    tool: Some(term(mm.unwrap_or(TEMPERATURE_FACET_MM), 1.0)),
                    ..Weights::default()
                };
                println!(
                    "{side}×{side} sweeps {sweeps}: {secs:.1} s, {} proposals, A_v {:.4}, V per edge {:.4}, strips per edge {:.4}, T per edge {:.4}",
                    a.proposals,
                    sm.a_v,
                    sm.v_count as f64 / edges,
                    strips as f64 / edges,
                    energies(f, &measure).t / edges
                );
            }
        }
    }
}
