//! The ordered start of the annealing, and how many domes it needs to stay within a depth.
//!
//! A single "dome" (p falling along every row, q along every column) leaves valleys only at
//! the seams, but its height is the running sum of half the slopes across the whole tile:
//! on the spiral 3.2 mm, where the paper milled 1–3 mm (issue 12). Splitting the tile into
//! k×k blocks, each a smaller dome made of an even share of every slope, keeps the order
//! (and the rows' closure) and divides the depth by about k, at the price of k seams per row.

use super::{anneal, Annealed, Schedule, Weights};
use crate::design::integrate::{fit_depth, integrate, surface_metrics, IntegrateMethod};
use crate::types::{Cancelled, Progress, Samples, SlopeField};

/// `[start, end)` of part `k` of `n` cut into `parts` near-equal pieces.
fn part(n: usize, parts: usize, k: usize) -> (usize, usize) {
    (k * n / parts, (k + 1) * n / parts)
}

/// A Knothe–Rosenblatt-style ordered start in `domes`×`domes` blocks: sample identities
/// (indices into `base`) by position. Within a block, columns are slabs of decreasing p,
/// each column sorted by decreasing q, so p never rises along a block's row and q never
/// along its column (valleys only at the seams). Samples are dealt to the blocks in
/// decreasing p, each to the block furthest below its share, so every block holds an
/// even share of the slopes.
pub(super) fn sorted_start(base: &SlopeField, domes: u32) -> Vec<u32> {
    let (w, h) = (base.w, base.h);
    let k = (domes.max(1) as usize).min(w).min(h).max(1);
    let mut ids: Vec<u32> = (0..(w * h) as u32).collect();
    let by_p = |a: &u32, b: &u32| {
        base.p[*b as usize]
            .total_cmp(&base.p[*a as usize])
            .then(a.cmp(b))
    };
    let by_q = |a: &u32, b: &u32| {
        base.q[*b as usize]
            .total_cmp(&base.q[*a as usize])
            .then(a.cmp(b))
    };
    ids.sort_by(by_p);
    // Blocks (bx, by) with their extents and capacities.
    let blocks: Vec<[usize; 4]> = (0..k * k)
        .map(|b| {
            let (x0, x1) = part(w, k, b % k);
            let (y0, y1) = part(h, k, b / k);
            [x0, x1, y0, y1]
        })
        .collect();
    let cap: Vec<usize> = blocks
        .iter()
        .map(|b| (b[1] - b[0]) * (b[3] - b[2]))
        .collect();
    let mut dealt: Vec<Vec<u32>> = cap.iter().map(|&c| Vec::with_capacity(c)).collect();
    for &id in &ids {
        // The block with the largest unfilled fraction of its capacity (lowest index on ties).
        let mut best = 0;
        let mut best_gap = f64::NEG_INFINITY;
        for (b, d) in dealt.iter().enumerate() {
            if d.len() >= cap[b] {
                continue;
            }
            let gap = 1.0 - d.len() as f64 / cap[b] as f64;
            if gap > best_gap {
                best_gap = gap;
                best = b;
            }
        }
        dealt[best].push(id);
    }
    let mut id_at = vec![0u32; w * h];
    for (b, [x0, x1, y0, y1]) in blocks.iter().copied().enumerate() {
        let bh = y1 - y0;
        let list = &mut dealt[b];
        list.sort_by(by_p);
        for x in 0..(x1 - x0) {
            let slab = &mut list[x * bh..(x + 1) * bh];
            slab.sort_by(by_q);
            for (y, &id) in slab.iter().enumerate() {
                id_at[(y0 + y) * w + x0 + x] = id;
            }
        }
    }
    id_at
}

/// The ordered start as a slope field.
fn start_field(base: &SlopeField, domes: u32) -> SlopeField {
    let id_at = sorted_start(base, domes);
    SlopeField {
        w: base.w,
        h: base.h,
        p: id_at.iter().map(|&i| base.p[i as usize]).collect(),
        q: id_at.iter().map(|&i| base.q[i as usize]).collect(),
    }
}

/// The fewest domes per side whose ordered start, integrated, is at most `max_depth_mm`
/// deep, with that depth; `None` when even the most domes tried (a quarter of the shorter
/// side) are deeper — the integration then has to clamp. The annealing starts from that
/// order and keeps most of it, so the start's depth is a good guide (and deterministic).
pub fn domes_for_depth(
    samples: &Samples,
    w: usize,
    h: usize,
    facet_size_mm: f64,
    max_depth_mm: f64,
    method: IntegrateMethod,
) -> Option<(u32, f64)> {
    // The samples in their given order (the start depends only on their slopes; the order
    // breaks ties), padded with zero slopes like the annealing's.
    let n = w * h;
    let slope = |k: usize, axis: usize| samples.slopes.get(k).map_or(0.0, |s| s[axis]);
    let base = SlopeField {
        w,
        h,
        p: (0..n).map(|k| slope(k, 0)).collect(),
        q: (0..n).map(|k| slope(k, 1)).collect(),
    };
    let most = (w.min(h) / 4).max(1) as u32;
    (1..=most).find_map(|k| {
        let f = integrate(&start_field(&base, k), facet_size_mm, method);
        let depth = f.top_mm() - f.bottom_mm();
        (depth <= max_depth_mm).then_some((k, depth))
    })
}

/// One arrangement `anneal_within_depth` tries: the whole tile from k×k ordered domes, or
/// k×k blocks each annealed as its own cyclic tile (`blocks::anneal_blocks`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Candidate {
    Domes(u32),
    Blocks(u32),
}

impl Candidate {
    /// Domes per side (a block is one dome).
    pub fn domes(self) -> u32 {
        match self {
            Candidate::Domes(k) | Candidate::Blocks(k) => k,
        }
    }
}

/// The fewest facets a side of a block `anneal_within_depth` tries: a cyclic block needs
/// room for its dome's rows to fall and turn back (the spiral's, measured, are 10 and 15).
const MIN_BLOCK_SIDE: u32 = 8;

/// What `anneal_within_depth` anneals for a w×h tile whose `k0` domes fit: `k0` and one
/// fewer domes, the fitting count first (so a tie keeps it), then the same counts as
/// blocks. A tile arranged block by block (issue 14) costs 100 times as much: `k0` domes
/// alone.
fn candidates(w: usize, h: usize, k0: u32) -> Vec<Candidate> {
    if super::blocks::plan(w, h, 1).is_some() {
        return vec![Candidate::Domes(k0)];
    }
    let fewest = k0.saturating_sub(1).max(1);
    let mut candidates: Vec<Candidate> = (fewest..=k0).rev().map(Candidate::Domes).collect();
    candidates.extend(
        (fewest.max(2)..=k0)
            .rev()
            .filter(|&k| (w.min(h) as u32) >= MIN_BLOCK_SIDE * k)
            .map(Candidate::Blocks),
    );
    candidates
}

/// A depth-bounded arrangement (issue 12). The annealing's energy cannot see the depth,
/// and the walls the depth then costs vary widely from one start to the next. So the dome
/// count whose ordered start fits (`domes_for_depth`, or the most tried) and one fewer are
/// both annealed — the integration fits the depth itself now, and the annealing flattens
/// a start: on the spiral within 2 mm two domes end 2.40 mm deep free and three 2.55 mm,
/// A_v 0.0515 against 0.0563 once fitted — and so are the same counts as k×k blocks, each
/// annealed as its own cyclic tile (`blocks::anneal_blocks`, at least [`MIN_BLOCK_SIDE`]
/// facets a side) and then polished by the whole tile's energy (the seams are other
/// blocks' wrap-around edges; with `Schedule::polish`). The one whose L1 heights, fitted
/// within the depth, have the least A_v is kept (the earlier candidate on ties: domes
/// before blocks, the larger count first). Deterministic. Returns the arrangement and the
/// candidate kept. Tiles of two or more 30×30 blocks (issue 14) anneal
/// once, from `domes_for_depth`'s count.
///
/// Why blocks: a whole-tile anneal does not keep its start's depth (the tool-aware
/// spiral's 4×4 domes end 3.3 mm deep free), a block's cyclic closure does. Measured with
/// `domes_harness` (spiral samples, tool-aware, within 2.0 mm; tile seeds 2009, 10, 3):
/// 2×2 domes fit at A_v 0.0726, 0.0792, 0.0599 and 3×3 domes at 0.0630, 0.0492, 0.0479;
/// 2×2 blocks end 2.10–2.14 mm deep free and fit at A_v 0.0363, 0.0372, 0.0391 with 297,
/// 306 and 294 valleys, and polished 2.11–2.15 mm, A_v 0.0323, 0.0329, 0.0362 with 238,
/// 205 and 226 valleys; polished 3×3 blocks 1.45–1.55 mm, A_v 0.0332, 0.0343, 0.0330, 236,
/// 208 and 250 valleys. As built (`max_depth = 2.0`, iteration 0 of the compensation
/// loop) the spiral's A_v went from 0.0656, 0.0535, 0.0558 (domes) to 0.0382, 0.0367,
/// 0.0392 (blocks) and 0.0342, 0.0335, 0.0374 (polished blocks), and its as-milled W1
/// from 1.571°, 1.472°, 1.411° to 1.482°, 1.409°, 1.472° and 1.349°, 1.346°, 1.386°.
///
/// Also tried on the spiral: each count from two seeds (lower A_v on average over six
/// tile seeds, but the tile's own seed won on the spiral, at twice the time), and 0.7× or
/// 1.5× the temperatures (no better over seeds).
///
/// `only` anneals that candidate alone: the compensation loop's later iterations reuse
/// the one iteration 0 kept, so an iteration differs from the last by what it sampled, not
/// by which start won (and costs one anneal instead of four).
#[allow(clippy::too_many_arguments)]
pub fn anneal_within_depth(
    samples: &Samples,
    w: usize,
    h: usize,
    weights: &Weights,
    schedule: &Schedule,
    seed: u64,
    facet_size_mm: f64,
    max_depth_mm: f64,
    only: Option<Candidate>,
    progress: &Progress,
) -> Result<(Annealed, Candidate), Cancelled> {
    let candidates = match only {
        Some(c) => vec![c],
        None => {
            let fits = domes_for_depth(
                samples,
                w,
                h,
                facet_size_mm,
                max_depth_mm,
                IntegrateMethod::LeastSquares,
            );
            let k0 = fits.map_or((w.min(h) / 4).max(1) as u32, |(k, _)| k);
            candidates(w, h, k0)
        }
    };
    let total = candidates.len() as f64;
    let mut best: Option<(f64, Annealed, Candidate)> = None;
    for (c, &candidate) in candidates.iter().enumerate() {
        let report = |f: f64| (progress.report)((c as f64 + f) / total);
        let part = Progress {
            cancel: progress.cancel,
            report: &report,
        };
        let a = match candidate {
            Candidate::Domes(k) => {
                let sc = Schedule {
                    domes: k,
                    ..*schedule
                };
                anneal(samples, w, h, weights, &sc, seed, &part)?
            }
            Candidate::Blocks(k) => {
                let k_us = k as usize;
                let a = super::blocks::anneal_blocks(
                    samples,
                    (w, h),
                    (k_us, k_us),
                    weights,
                    schedule,
                    seed,
                    &part,
                )?;
                // The seams are wrap-around edges of other blocks: mend them by the
                // whole tile's energy.
                if schedule.polish {
                    super::polish_arrangement(a, weights, &part)?
                } else {
                    a
                }
            }
        };
        // A lone candidate (reused, or a tile arranged block by block) is kept unscored:
        // the integrate stage fits it within the depth anyway.
        if candidates.len() == 1 {
            return Ok((a, candidate));
        }
        let mut f = integrate(&a.field, facet_size_mm, IntegrateMethod::L1);
        // The stage refuses a sample too steep for the depth before it anneals.
        let a_v = match fit_depth(&mut f, max_depth_mm) {
            Ok(_) => surface_metrics(&f).a_v,
            Err(_) => f64::INFINITY,
        };
        if best.as_ref().is_none_or(|(b, _, _)| a_v < *b) {
            best = Some((a_v, a, candidate));
        }
    }
    let (_, a, candidate) = best.expect("at least one candidate");
    Ok((a, candidate))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::arrange::random_arrangement;
    use crate::design::arrange::tests::random_samples;

    #[test]
    fn domes_keep_every_sample_and_their_order() {
        for (w, h, k) in [(7, 5, 1), (7, 5, 2), (9, 9, 3), (4, 6, 2)] {
            let s = random_samples(w * h, (w + 10 * h) as u64);
            let base = random_arrangement(&s, w, h, 1);
            let id_at = sorted_start(&base, k);
            let mut seen = id_at.clone();
            seen.sort();
            assert_eq!(seen, (0..(w * h) as u32).collect::<Vec<_>>());
            let f = start_field(&base, k);
            // Inside a block p never rises along a row and q never along a column.
            for b in 0..(k * k) as usize {
                let ku = k as usize;
                let (x0, x1) = part(w, ku, b % ku);
                let (y0, y1) = part(h, ku, b / ku);
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        if x + 1 < x1 {
                            assert!(f.p[i + 1] <= f.p[i], "{w}x{h}/{k}: p rises at {x},{y}");
                        }
                        if y + 1 < y1 {
                            assert!(f.q[i + w] <= f.q[i], "{w}x{h}/{k}: q rises at {x},{y}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn more_domes_are_shallower() {
        let (w, h) = (24, 24);
        let s = random_samples(w * h, 3);
        let base = random_arrangement(&s, w, h, 0);
        let depth = |k| {
            let f = integrate(&start_field(&base, k), 1.0, IntegrateMethod::LeastSquares);
            f.top_mm() - f.bottom_mm()
        };
        let (d1, d2, d3) = (depth(1), depth(2), depth(3));
        assert!(d2 < 0.7 * d1 && d3 < d2, "{d1} {d2} {d3}");
        let (k, d) = domes_for_depth(
            &s,
            w,
            h,
            1.0,
            0.5 * (d1 + d2),
            IntegrateMethod::LeastSquares,
        )
        .unwrap();
        assert_eq!(k, 2);
        assert!((d - d2).abs() < 1e-9);
        assert!(domes_for_depth(&s, w, h, 1.0, 1e-3, IntegrateMethod::LeastSquares).is_none());
    }

    /// Whole tiles try their fitting dome count and one fewer, as domes and as blocks of
    /// at least `MIN_BLOCK_SIDE` facets; tiles arranged block by block only the fitting
    /// count.
    #[test]
    fn depth_candidates_are_domes_then_blocks() {
        use Candidate::{Blocks, Domes};
        assert_eq!(
            candidates(30, 30, 3),
            [Domes(3), Domes(2), Blocks(3), Blocks(2)]
        );
        assert_eq!(candidates(30, 17, 3), [Domes(3), Domes(2), Blocks(2)]);
        assert_eq!(candidates(12, 40, 2), [Domes(2), Domes(1)]);
        assert_eq!(candidates(30, 30, 1), [Domes(1)]);
        assert_eq!(candidates(59, 20, 5), [Domes(5), Domes(4)]);
        assert_eq!(candidates(60, 30, 2), [Domes(2)]);
        assert_eq!(candidates(300, 300, 4), [Domes(4)]);
    }

    /// `share` of the depth of one dome of `samples` on 0.9 mm facets.
    fn share_of_one_dome(samples: &Samples, w: usize, h: usize, share: f64) -> f64 {
        let one = integrate(
            &start_field(&random_arrangement(samples, w, h, 0), 1),
            0.9,
            IntegrateMethod::LeastSquares,
        );
        share * (one.top_mm() - one.bottom_mm())
    }

    /// The A_v of an arrangement's L1 heights on 0.9 mm facets fitted within `limit`,
    /// which they must then meet.
    fn fitted_a_v(a: &Annealed, limit: f64) -> f64 {
        let mut f = integrate(&a.field, 0.9, IntegrateMethod::L1);
        fit_depth(&mut f, limit).unwrap();
        assert!(f.top_mm() - f.bottom_mm() <= limit);
        surface_metrics(&f).a_v
    }

    /// The depth-bounded arrangement fits the depth, tries the fitting dome count and one
    /// fewer, and keeps the one with less wall: never more than the fitting count alone.
    #[test]
    fn depth_bounded_arrangement_keeps_the_least_wall() {
        use crate::design::arrange::{anneal, Schedule, Weights};
        use crate::types::no_progress;
        let (w, h) = (20, 14);
        let samples = random_samples(w * h, 8);
        let schedule = Schedule {
            sweeps: 300,
            restarts: 1,
            ..Default::default()
        };
        let weights = Weights::default();
        let limit = share_of_one_dome(&samples, w, h, 0.6);
        let fitted_a_v = |a: &Annealed| fitted_a_v(a, limit);
        let (k0, _) =
            domes_for_depth(&samples, w, h, 0.9, limit, IntegrateMethod::LeastSquares).unwrap();
        assert!(k0 >= 2, "{k0}");
        let (a, kept) = no_progress(|p| {
            anneal_within_depth(&samples, w, h, &weights, &schedule, 5, 0.9, limit, None, p)
        })
        .unwrap();
        let k = kept.domes();
        assert!(k == k0 || k + 1 == k0, "{k} vs {k0}");
        // The compensation loop's later iterations anneal the kept candidate alone: on the
        // same samples that is the same arrangement.
        let (again, c) = no_progress(|p| {
            anneal_within_depth(
                &samples,
                w,
                h,
                &weights,
                &schedule,
                5,
                0.9,
                limit,
                Some(kept),
                p,
            )
        })
        .unwrap();
        assert_eq!(c, kept);
        assert_eq!(again.field, a.field);
        let alone = no_progress(|p| {
            let sc = Schedule {
                domes: k0,
                ..schedule
            };
            anneal(&samples, w, h, &weights, &sc, 5, p)
        })
        .unwrap();
        assert!(fitted_a_v(&a) <= fitted_a_v(&alone));
        // The samples are all still there.
        let mut got: Vec<[f64; 2]> = (0..w * h).map(|i| [a.field.p[i], a.field.q[i]]).collect();
        let mut want = samples.slopes.clone();
        got.sort_by(|x, y| x[0].total_cmp(&y[0]).then(x[1].total_cmp(&y[1])));
        want.sort_by(|x, y| x[0].total_cmp(&y[0]).then(x[1].total_cmp(&y[1])));
        assert_eq!(got, want);
    }

    /// On a tile with room for blocks, the depth-bounded arrangement keeps exactly the
    /// least wall, once fitted within the depth, of the dome starts and the k×k cyclic
    /// blocks, polished (off-centre, asymmetric samples on an oblong tile). On these
    /// samples the candidates are within 6 % of each other and a dome start wins; on the
    /// spiral the blocks have about half the domes' wall (`anneal_within_depth`'s doc).
    #[test]
    fn depth_bounded_arrangement_tries_blocks() {
        use crate::design::arrange::{
            anneal, blocks::anneal_blocks, polish_arrangement, Schedule, Weights,
        };
        use crate::types::no_progress;
        let (w, h) = (26, 18);
        // A sunflower over an off-centre annulus of slopes, like a sampling of a spiral's
        // ring (uniform random slopes close no row and need walls anyway).
        let n = w * h;
        let samples = Samples {
            slopes: (0..n)
                .map(|k| {
                    let r = 0.1 + 0.2 * ((k as f64 + 0.5) / n as f64).sqrt();
                    let t = k as f64 * 2.399_963;
                    [0.04 + r * t.cos(), -0.02 + 0.8 * r * t.sin()]
                })
                .collect(),
        };
        let schedule = Schedule {
            sweeps: 1500,
            restarts: 1,
            ..Default::default()
        };
        let weights = Weights::default();
        let limit = share_of_one_dome(&samples, w, h, 0.42);
        let fitted_a_v = |a: &Annealed| fitted_a_v(a, limit);
        let (k0, _) =
            domes_for_depth(&samples, w, h, 0.9, limit, IntegrateMethod::LeastSquares).unwrap();
        let counts = (k0.saturating_sub(1).max(1))..=k0;
        let domes: Vec<f64> = counts
            .clone()
            .map(|k| {
                let sc = Schedule {
                    domes: k,
                    ..schedule
                };
                fitted_a_v(&no_progress(|p| anneal(&samples, w, h, &weights, &sc, 5, p)).unwrap())
            })
            .collect();
        let blocks: Vec<f64> = counts
            .filter(|&k| k >= 2 && h as u32 >= MIN_BLOCK_SIDE * k)
            .map(|k| {
                let k = k as usize;
                let a = no_progress(|p| {
                    let a = anneal_blocks(&samples, (w, h), (k, k), &weights, &schedule, 5, p)?;
                    polish_arrangement(a, &weights, p)
                })
                .unwrap();
                fitted_a_v(&a)
            })
            .collect();
        assert!(!blocks.is_empty(), "k0 {k0}");
        let least = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let (a, _) = no_progress(|p| {
            anneal_within_depth(&samples, w, h, &weights, &schedule, 5, 0.9, limit, None, p)
        })
        .unwrap();
        let kept = fitted_a_v(&a);
        assert_eq!(
            kept,
            least(&domes).min(least(&blocks)),
            "{domes:?} {blocks:?}"
        );
    }

    /// What `max_depth = 2.0` costs the spiral: the pipeline's 900 samples, tool-aware as
    /// the stage arranges them, from k×k domes at a temperature scale, integrated (L1) and
    /// fitted within the depth.
    /// `GLINT_DOMES=2,3 GLINT_DOMES_TSCALE=1,0.7 cargo test --release --lib domes_harness -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn domes_harness() {
        use crate::design::arrange::Schedule;
        use crate::project::model::ArrangementDef;
        use crate::types::no_progress;
        let env = |k: &str, d: &str| std::env::var(k).unwrap_or(d.into());
        let list = |k: &str, d: &str| -> Vec<f64> {
            env(k, d)
                .split(',')
                .filter_map(|x| x.parse().ok())
                .collect()
        };
        let depth: f64 = env("GLINT_DOMES_DEPTH", "2.0").parse().unwrap();
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let project = crate::project::load(&root.join("projects/spiral.toml")).unwrap();
        let (mfd, _) = crate::bench::recentred_mfd(&project).unwrap();
        let sample_seed = project.tiles[0].seed.value;
        let s = crate::design::sample::sample(&mfd, 900, &Default::default(), sample_seed)
            .unwrap()
            .samples;
        let tool = crate::machining::bench::spiral_tool();
        let def = ArrangementDef::default();
        let wts = def.tool_aware_weights(&tool, 1.016);
        let schedule = def.tool_aware_schedule(&tool);
        if env("GLINT_DOMES_SELECT", "0") == "1" {
            for seed in list("GLINT_DOMES_SEEDS", "2009") {
                let (a, k) = no_progress(|p| {
                    let seed = seed as u64;
                    anneal_within_depth(&s, 30, 30, &wts, &schedule, seed, 1.016, depth, None, p)
                })
                .unwrap();
                let mut f = integrate(&a.field, 1.016, IntegrateMethod::L1);
                fit_depth(&mut f, depth).unwrap();
                let m = surface_metrics(&f);
                println!(
                    "selected seed {seed}: {k:?} A_v {:.4} depth {:.4} V {}",
                    m.a_v, m.depth_mm, m.v_count
                );
            }
            return;
        }
        for k in list("GLINT_DOMES_BLOCKS", "") {
            for seed in list("GLINT_DOMES_SEEDS", "2009") {
                let k = k as usize;
                let a = no_progress(|p| {
                    let a = super::super::blocks::anneal_blocks(
                        &s,
                        (30, 30),
                        (k, k),
                        &wts,
                        &schedule,
                        seed as u64,
                        p,
                    )?;
                    super::super::polish_arrangement(a, &wts, p)
                })
                .unwrap();
                let mut f = integrate(&a.field, 1.016, IntegrateMethod::L1);
                let free = surface_metrics(&f);
                fit_depth(&mut f, depth).unwrap();
                let m = surface_metrics(&f);
                println!(
                    "blocks {k} seed {seed}: free A_v {:.4} depth {:.3}; fitted A_v {:.4} depth {:.4}; V {}",
                    free.a_v, free.depth_mm, m.a_v, m.depth_mm, m.v_count
                );
            }
        }
        for k in list("GLINT_DOMES", "3") {
            for ts in list("GLINT_DOMES_TSCALE", "1") {
                for seed in list("GLINT_DOMES_SEEDS", "2009") {
                    let seed = seed as u64;
                    let sc = Schedule {
                        domes: k as u32,
                        t_start: schedule.t_start * ts,
                        t_end: schedule.t_end * ts,
                        ..schedule
                    };
                    let a = no_progress(|p| anneal(&s, 30, 30, &wts, &sc, seed, p)).unwrap();
                    let mut f = integrate(&a.field, 1.016, IntegrateMethod::L1);
                    let free = surface_metrics(&f);
                    fit_depth(&mut f, depth).unwrap();
                    let m = surface_metrics(&f);
                    println!(
                    "k {k} tscale {ts} seed {seed}: free A_v {:.4} depth {:.3}; fitted A_v {:.4} depth {:.4}; V {} E {:.4e} T {:.2}",
                    free.a_v, free.depth_mm, m.a_v, m.depth_mm, m.v_count, a.energies.e, a.energies.t
                );
                }
            }
        }
    }
}
