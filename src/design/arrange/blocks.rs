//! Large tiles as blocks of about 30×30 facets (issue 14).
//!
//! The annealing was tuned on the 30×30 spiral, and its per-facet quality does not carry
//! over to larger grids: measured with `scaling_quality` on the spiral at 100×100, the full
//! 7,000 sweeps took 102 s for A_v 0.0529 and 0.158 valleys per edge, against 0.0412 and
//! 0.122 at 30×30 (fewer sweeps lower A_v a little but raise the valleys to 0.21). The
//! weights of eq. 4 scale differently with the grid (C and V by (w·h)², I by (w+h)⁴), and
//! one large dome is deep and slow to repair.
//!
//! So a large tile is cut into blocks of about [`BLOCK_SIDE`] facets a side. Every block gets
//! an even share of the slopes, spread over slope space like a sampling of its own (so its
//! rows and columns can close by themselves, and the tile's line sums, sums of the
//! blocks', close with them), and is arranged as its own cyclic tile by the 30×30 schedule
//! with half the sweeps. Measured by `glint bench scale` (tool-aware, 300×300 × 0.254 mm
//! against the 30×30 spiral's 0.1494 valleys per edge, with the temperature probe of
//! `Schedule::temperature_tool`): a third of the sweeps gave +10.9 % valleys per edge, half
//! +9.7 % with A_v −4.4 % and a 292 s arrangement on a loaded machine (a tenth, without
//! the probe: +31 %). The blocks are independent, so they run in parallel, each from its
//! own seed, and are collected in block order: the result is the same for any number of
//! threads.
//!
//! The seams between blocks are left as they are. A seam is its block's own wrap-around
//! edge: p falls along every row of a dome and q along every column, so each row and column
//! turns back up once, at the seam, as at a 30×30 tile's wrap (measured on a 90×90 spiral:
//! 100 % of the seam edges are valleys, 11 % of the others). Per edge that is the 30×30
//! tile's share, and no local pass can mend it without breaking a dome: a greedy pass with
//! the whole tile's ΔE raised A_v from 0.0377 to 0.0400 and the valleys per edge from 0.139
//! to 0.162 at 300×300, and a cold anneal of blocks offset by half a block with their frames
//! fixed never found a state below its start.
//!
//! Measured on the spiral with `scaling_quality` (default schedule, nice'd, machine loaded):
//! 100×100 in 25 s, A_v 0.0392, 0.138 valleys per edge; 210×210 in 59 s, 0.0378, 0.146;
//! 300×300 in 117 s, A_v 0.0377, 0.139 valleys per edge (the shipped 30×30 spiral: 0.0421,
//! 0.149). Dealing each block its p band with q at random instead gave 0.275 valleys per
//! edge at 300×300: a rougher sampling of the slopes anneals to more valleys.
//!
//! Where the 300×300 tile's remaining excess of valleys came from, measured with
//! `vedge_harness` on the pipeline's own spiral samples (tool-aware; 20 of the 100 blocks,
//! 40 for the temperatures):
//! - Not the sampling. Blocks dealt from the 90,000 samples, with the tool priced as on
//!   1.016 mm facets, have 0.1541 valleys per edge; 30×30 tiles of 900-sample CCVTs of their
//!   own, 0.1535 (20 each). The shipped spiral (seed 2009, 0.1494) is one such draw, 3 %
//!   below their mean; a block's count spreads by about ±7 %.
//! - The tool on small facets. On 0.254 mm facets the tip's V strip is 4× a facet's share
//!   and the mis-cut width is 90 % of E (75 % at 1.016 mm): the blocks have 4.5 % more
//!   valleys than priced as on 1.016 mm facets, for 1.4 % less mis-cut width.
//! - The temperature. At the schedule's first temperatures (t_start 0.01, t_end 0.002) the
//!   blocks had A_v 0.0391, 0.1617 valleys per edge and 0.0141 mis-cut per edge; at 0.8×
//!   0.0400, 0.1497, 0.0141; at 0.7× 0.0390, 0.1440, 0.0140, E within 0.2 % (its closure
//!   term I 10 % higher): a colder anneal repairs the closure with fewer breaks of the
//!   dome's order, a hotter one breaks more (2×: 0.198). More restarts lower E and raise the
//!   valleys (6 restarts: 0.1638), so the extra time is not spent on them. Blocks annealed
//!   at 0.7× of those temperatures from arrange version 7.
//!
//! The whole-tile schedule was too hot as well: the spiral's 30×30 tile at 0.7× measured
//! A_v 0.0346 and 0.1228 valleys per edge at a lower E, and as built (issue 12, tool-aware,
//! seed 2009) as-milled W1 1.212° against 1.323°, A_v 0.0402 with V 221 against 0.0494 with
//! 269; with `max_depth = 2.0` 1.337° against 1.711°. So from arrange version 9 the default
//! schedule itself is 0.7× as hot (t_start 0.007, t_end 0.0014). The 30×30 spiral then
//! keeps 230 valleys (0.1278 per edge), and blocks at the old absolute temperatures would
//! be 13 % above it (0.1440), so they stay at [`BLOCK_TEMPERATURE`] = 0.7× of the schedule,
//! 0.49× of the first one. Measured with `vedge_harness` on 40 blocks, relative to the new
//! schedule: 1× A_v 0.0390, 0.1440 valleys per edge, E 1.0454e-5; 0.7× 0.0379, 0.1305,
//! 1.0494e-5; 0.5× 0.0376, 0.1195, 1.0538e-5; the mis-cut per edge 0.0140 at all three and
//! the closure term I +10 % and +20 %.
//!
//! Blocks price the tool as on [`TEMPERATURE_FACET_MM`] facets (arrange version 10), the
//! facets the schedule and `w_tool` were tuned on, as the temperature probe already did. On
//! 0.254 mm facets the real tip is four times a facet's share, the tool term 90 % of E, and
//! the annealer traded closure for it without getting fewer valleys. `vedge_harness` on 40
//! blocks (`GLINT_VEDGE_BLOCK_MM`): priced on 0.254 mm, A_v 0.0379 and 0.1305 valleys per
//! edge; on 1.016 mm, 0.0336 and 0.1190, for 2 % more mis-cut width (0.0143 per edge
//! against 0.0140). The whole 300×300 tile (`glint build`, tool-aware, iteration 0) went
//! from A_v 0.0427, 0.1306 valleys per edge and as-milled W1 2.016° to 0.0382, 0.1198 and
//! 1.829°; against the 30×30 spiral's 0.0388 and 0.1278 that is A_v +10.2 % → −1.6 %.

use super::energy::{energies, Weights};
use super::{anneal, random_arrangement, Annealed, Schedule};
use crate::design::sample::hilbert_d;
use crate::types::{Cancelled, Progress, Samples, SlopeField, TracePoint};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The block side the default schedule was tuned on (the 30×30 spiral).
pub(super) const BLOCK_SIDE: usize = 30;
/// Sweeps per block = the schedule's sweeps / this (3,500 by default).
const BLOCK_SWEEP_DIVISOR: u32 = 2;
/// A block anneals at this fraction of the schedule's temperatures (module doc: on 0.254 mm
/// facets it keeps more of the dome's order, for the same mis-cut width).
const BLOCK_TEMPERATURE: f64 = 0.7;

/// Blocks per side (x, y) for a w×h tile, or `None` when the tile is arranged whole: only
/// tiles at least two blocks in area are cut, so every tile up to 59 facets a side (all the
/// shipped examples) keeps the whole-tile annealing unchanged. `domes` (for `max_depth`)
/// asks for at least that many blocks per side, each block being one dome.
pub(super) fn plan(w: usize, h: usize, domes: u32) -> Option<(usize, usize)> {
    let (kx, ky) = (w / BLOCK_SIDE, h / BLOCK_SIDE);
    if kx * ky < 2 {
        return None;
    }
    let d = domes.max(1) as usize;
    Some((kx.max(d).min(w), ky.max(d).min(h)))
}

/// `[start, end)` of part `k` of `n` cut into `parts` near-equal pieces.
fn part(n: usize, parts: usize, k: usize) -> (usize, usize) {
    (k * n / parts, (k + 1) * n / parts)
}

/// Order of the Hilbert curve the samples are ranked along (2^16 cells a side).
const HILBERT_ORDER: u32 = 16;

/// Deal the sample identities (indices into `base`) to blocks of the given capacities so
/// that every block's share is spread over slope space like a sampling of its own: the
/// samples ranked along a Hilbert curve over their bounding box, cut into runs of one
/// sample per block (each run a small cluster in slope space), each run to the blocks
/// furthest below their share, who gets which sample of a run rotating from run to run.
/// (A share dealt by p alone, with q at random within each p band, is a rougher sampling
/// and anneals to more valleys.)
fn deal(base: &SlopeField, cap: &[usize]) -> Vec<Vec<u32>> {
    let nb = cap.len();
    let n = base.p.len();
    let bounds = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, (hi - lo).max(1e-300))
    };
    let ((p0, pw), (q0, qw)) = (bounds(&base.p), bounds(&base.q));
    let cells = ((1u64 << HILBERT_ORDER) - 1) as f64;
    let key = |i: usize| {
        let x = ((base.p[i] - p0) / pw * cells).round() as u64;
        let y = ((base.q[i] - q0) / qw * cells).round() as u64;
        hilbert_d(HILBERT_ORDER, x, y)
    };
    let mut ids: Vec<(u64, u32)> = (0..n).map(|i| (key(i), i as u32)).collect();
    ids.sort_unstable();
    let mut dealt: Vec<Vec<u32>> = cap.iter().map(|&c| Vec::with_capacity(c)).collect();
    for (g, run) in ids.chunks(nb).enumerate() {
        // Which blocks take this run: each pick the block furthest below its share.
        let mut takers: Vec<usize> = Vec::with_capacity(run.len());
        let mut taken = vec![0usize; nb];
        for _ in 0..run.len() {
            let mut best = (f64::NEG_INFINITY, 0);
            for (b, d) in dealt.iter().enumerate() {
                let held = d.len() + taken[b];
                if held >= cap[b] {
                    continue;
                }
                let gap = 1.0 - held as f64 / cap[b] as f64;
                if gap > best.0 {
                    best = (gap, b);
                }
            }
            taken[best.1] += 1;
            takers.push(best.1);
        }
        takers.sort_unstable();
        let len = takers.len();
        for (j, &(_, id)) in run.iter().enumerate() {
            dealt[takers[(j + g) % len]].push(id);
        }
    }
    dealt
}

/// Anneal a large tile as `kx`×`ky` independent blocks (module doc).
#[allow(clippy::too_many_arguments)]
pub(super) fn anneal_blocks(
    samples: &Samples,
    (w, h): (usize, usize),
    (kx, ky): (usize, usize),
    weights: &Weights,
    schedule: &Schedule,
    seed: u64,
    progress: &Progress,
) -> Result<Annealed, Cancelled> {
    let base = random_arrangement(samples, w, h, seed);
    let rects: Vec<[usize; 4]> = (0..kx * ky)
        .map(|b| {
            let (x0, x1) = part(w, kx, b % kx);
            let (y0, y1) = part(h, ky, b / kx);
            [x0, x1, y0, y1]
        })
        .collect();
    let cap: Vec<usize> = rects
        .iter()
        .map(|r| (r[1] - r[0]) * (r[3] - r[2]))
        .collect();
    let shares = deal(&base, &cap);
    let block_schedule = Schedule {
        sweeps: (schedule.sweeps / BLOCK_SWEEP_DIVISOR).max(1),
        t_start: schedule.t_start * BLOCK_TEMPERATURE,
        t_end: schedule.t_end * BLOCK_TEMPERATURE,
        domes: 1,
        ..*schedule
    };
    // Each block is a 30×30 tile and anneals the energy the schedule was tuned on: a
    // tool-aware block prices the tool as on TEMPERATURE_FACET_MM facets, like the
    // temperature probe (`Schedule::temperature_tool`; module doc, last section).
    let block_weights = schedule.tuned_weights(weights);
    let done = AtomicU64::new(0);
    let nb = rects.len() as f64;
    let quiet = |_f: f64| {};
    let cancel: &AtomicBool = progress.cancel;
    let blocks: Vec<Result<Annealed, Cancelled>> = rects
        .par_iter()
        .zip(&shares)
        .enumerate()
        .map(|(b, (r, ids))| {
            let s = Samples {
                slopes: ids
                    .iter()
                    .map(|&i| [base.p[i as usize], base.q[i as usize]])
                    .collect(),
            };
            let bseed = seed ^ 0xB10C_u64.wrapping_mul(0x9E37_79B9_7F4A_7C15 ^ (b as u64 + 1));
            let p = Progress {
                cancel,
                report: &quiet,
            };
            let a = anneal(
                &s,
                r[1] - r[0],
                r[3] - r[2],
                &block_weights,
                &block_schedule,
                bseed,
                &p,
            )?;
            let k = done.fetch_add(1, Ordering::Relaxed) + 1;
            (progress.report)(0.95 * k as f64 / nb);
            Ok(a)
        })
        .collect();
    let blocks: Vec<Annealed> = blocks.into_iter().collect::<Result<_, _>>()?;
    let mut field = SlopeField {
        w,
        h,
        p: vec![0.0; w * h],
        q: vec![0.0; w * h],
    };
    for (r, a) in rects.iter().zip(&blocks) {
        let bw = r[1] - r[0];
        for y in 0..r[3] - r[2] {
            for x in 0..bw {
                let (from, to) = (y * bw + x, (r[2] + y) * w + r[0] + x);
                field.p[to] = a.field.p[from];
                field.q[to] = a.field.q[from];
            }
        }
    }
    (progress.report)(1.0);
    Ok(Annealed {
        energies: energies(&field, weights),
        field,
        trace: mean_trace(&blocks),
        proposals: blocks.iter().map(|a| a.proposals).sum(),
        accepted: blocks.iter().map(|a| a.accepted).sum(),
        max_rel_drift: blocks.iter().map(|a| a.max_rel_drift).fold(0.0, f64::max),
    })
}

/// The blocks' energy traces as one: proposals summed over the blocks, energy their mean
/// (each block's E is on its own w·h scale, so the mean is what a block's trace would show).
fn mean_trace(blocks: &[Annealed]) -> Vec<TracePoint> {
    let len = blocks.iter().map(|a| a.trace.len()).min().unwrap_or(0);
    let nb = blocks.len().max(1) as f64;
    (0..len)
        .map(|j| TracePoint {
            proposals: blocks.iter().map(|a| a.trace[j].proposals).sum(),
            temperature: blocks.iter().map(|a| a.trace[j].temperature).sum::<f64>() / nb,
            energy: blocks.iter().map(|a| a.trace[j].energy).sum::<f64>() / nb,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::arrange::tests::random_samples;
    use crate::types::no_progress;

    #[test]
    fn only_tiles_of_two_blocks_or_more_are_cut() {
        assert_eq!(plan(30, 30, 1), None);
        assert_eq!(plan(59, 59, 1), None);
        assert_eq!(plan(30, 30, 3), None);
        assert_eq!(plan(60, 30, 1), Some((2, 1)));
        assert_eq!(plan(300, 300, 1), Some((10, 10)));
        assert_eq!(plan(95, 61, 4), Some((4, 4)));
    }

    /// Every block gets its capacity, every sample goes to one block, and the shares are
    /// even in p and in q: each block's mean slope is close to the tile's (asymmetric,
    /// off-centre samples, unequal block sizes).
    #[test]
    fn shares_are_even_in_p_and_q_and_spread() {
        let (w, h) = (67, 61);
        let mut s = random_samples(w * h, 4);
        for x in &mut s.slopes {
            *x = [x[0] * 1.7 + 0.2, x[1] * x[1] * 3.0 - 0.1];
        }
        let base = random_arrangement(&s, w, h, 9);
        let (kx, ky) = plan(w, h, 1).unwrap();
        let cap: Vec<usize> = (0..kx * ky)
            .map(|b| {
                let (x0, x1) = part(w, kx, b % kx);
                let (y0, y1) = part(h, ky, b / kx);
                (x1 - x0) * (y1 - y0)
            })
            .collect();
        let shares = deal(&base, &cap);
        let mut all: Vec<u32> = shares.iter().flatten().copied().collect();
        all.sort();
        assert_eq!(all, (0..(w * h) as u32).collect::<Vec<_>>());
        let mean = |ids: &[u32], v: &[f64]| {
            ids.iter().map(|&i| v[i as usize]).sum::<f64>() / ids.len() as f64
        };
        let everyone: Vec<u32> = (0..(w * h) as u32).collect();
        let (mp, mq) = (mean(&everyone, &base.p), mean(&everyone, &base.q));
        for (ids, &c) in shares.iter().zip(&cap) {
            assert_eq!(ids.len(), c);
            assert!((mean(ids, &base.p) - mp).abs() < 0.01, "p");
            assert!((mean(ids, &base.q) - mq).abs() < 0.01, "q");
        }
    }

    /// A tool-aware block anneals with the tool the schedule's temperatures were probed with
    /// (as on 1.016 mm facets), not the one on the tile's own small facets; the tile's
    /// reported energies still price its real facets.
    #[test]
    fn blocks_price_the_tool_as_on_the_tuned_facets() {
        use super::super::{spiral_tool_term as term, TEMPERATURE_FACET_MM};
        let (w, h) = (60, 30);
        let s = random_samples(w * h, 21);
        let real = Weights {
            tool: Some(term(0.254)),
            ..Weights::default()
        };
        let tuned = Weights {
            tool: Some(term(TEMPERATURE_FACET_MM)),
            ..Weights::default()
        };
        let probed = Schedule {
            sweeps: 200,
            temperature_tool: tuned.tool,
            ..Schedule::default()
        };
        let run = |wts: &Weights, sc: &Schedule| {
            no_progress(|p| anneal(&s, w, h, wts, sc, 5, p)).unwrap()
        };
        let blocks = run(&real, &probed);
        assert_eq!(blocks.field, run(&tuned, &probed).field);
        assert_eq!(blocks.energies, energies(&blocks.field, &real));
        // Without the probe the blocks price the real facets, and arrange differently.
        let own = Schedule {
            temperature_tool: None,
            ..probed
        };
        assert_ne!(blocks.field, run(&real, &own).field);
        // A tool-blind energy stays tool-blind whatever the probe.
        let blind = run(&Weights::default(), &probed);
        assert_eq!(blind.energies.t, 0.0);
        assert_eq!(blind, run(&Weights::default(), &own));
    }

    /// A cut tile is a permutation of the samples, deterministic, far below a random
    /// arrangement in E, and each block keeps the order of its dome start (far fewer
    /// valleys than a random arrangement).
    #[test]
    fn blocks_arrange_a_large_tile() {
        let (w, h) = (64, 61);
        let s = random_samples(w * h, 12);
        let wts = Weights::default();
        let sc = Schedule {
            sweeps: 300,
            ..Schedule::default()
        };
        let run = || no_progress(|p| anneal(&s, w, h, &wts, &sc, 3, p)).unwrap();
        // The same on one thread as on two (blocks collected in block order).
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(run)
        };
        let a = on(2);
        assert_eq!(a, on(1));
        let mut got: Vec<[f64; 2]> = (0..w * h).map(|i| [a.field.p[i], a.field.q[i]]).collect();
        let mut want = s.slopes.clone();
        got.sort_by(|x, y| x[0].total_cmp(&y[0]).then(x[1].total_cmp(&y[1])));
        want.sort_by(|x, y| x[0].total_cmp(&y[0]).then(x[1].total_cmp(&y[1])));
        assert_eq!(got, want);
        let r = energies(&random_arrangement(&s, w, h, 3), &wts);
        assert!(a.energies.e < 0.2 * r.e, "{} vs {}", a.energies.e, r.e);
        assert!(
            a.energies.v_count * 2 < r.v_count,
            "{} vs {}",
            a.energies.v_count,
            r.v_count
        );
    }

    /// The pipeline's own spiral samples, for [`vedge_harness`].
    fn pipeline_samples(n: usize) -> Samples {
        seeded_samples(n, None)
    }

    /// `n` CCVT samples of the spiral's recentred MFD, as the pipeline draws them (seed:
    /// the tile's, unless given). Drawn afresh every run (about 5 s for 90,000), so the
    /// harness never reads samples an older build left behind.
    fn seeded_samples(n: usize, seed: Option<u64>) -> Samples {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let project = crate::project::load(&root.join("projects/spiral.toml")).unwrap();
        let (mfd, _) = crate::bench::recentred_mfd(&project).unwrap();
        let seed = seed.unwrap_or(project.tiles[0].seed.value);
        crate::design::sample::sample(&mfd, n, &Default::default(), seed)
            .unwrap()
            .samples
    }

    /// Where the 300×300 tile's excess valleys come from: the pipeline's 900 and 90,000
    /// spiral samples, tool-aware as the stage arranges them, the 30×30 whole against some of
    /// the 300×300's blocks (each cyclic, so its wrap stands for its seam).
    /// `GLINT_VEDGE_BLOCKS=10 GLINT_VEDGE_SWEEPS=3500 cargo test --release --lib vedge_harness -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn vedge_harness() {
        use crate::project::model::ArrangementDef;
        let env = |k: &str, d: &str| std::env::var(k).unwrap_or(d.into());
        let nblocks: usize = env("GLINT_VEDGE_BLOCKS", "10").parse().unwrap();
        let small_sweeps: Vec<u32> = env("GLINT_VEDGE_SMALL_SWEEPS", "7000")
            .split(',')
            .filter_map(|x| x.parse().ok())
            .collect();
        let block_sweeps: u32 = env("GLINT_VEDGE_SWEEPS", "3500").parse().unwrap();
        let tool = crate::machining::bench::spiral_tool();
        let av = |f: &SlopeField, mm: f64| {
            use crate::design::integrate::{integrate, surface_metrics};
            surface_metrics(&integrate(f, mm, Default::default())).a_v
        };
        let def = ArrangementDef::default();
        let schedule = def.tool_aware_schedule(&tool);
        for &sw in &small_sweeps {
            let s = pipeline_samples(900);
            let wts = def.tool_aware_weights(&tool, 1.016);
            let ts: f64 = env("GLINT_VEDGE_SMALL_TSCALE", "1").parse().unwrap();
            let sc = Schedule {
                sweeps: sw,
                t_start: schedule.t_start * ts,
                t_end: schedule.t_end * ts,
                ..schedule
            };
            let t = std::time::Instant::now();
            let a = no_progress(|p| anneal(&s, 30, 30, &wts, &sc, 2009, p)).unwrap();
            let sm = av(&a.field, 1.016);
            println!(
                "30×30 sweeps {sw} tscale {ts}: {:.1} s, A_v {sm:.4}, V per edge {:.4}, E {:.4e} C {:.4} T {:.1}",
                t.elapsed().as_secs_f64(),
                a.energies.v_count as f64 / 1800.0,
                a.energies.e,
                a.energies.c,
                a.energies.t
            );
        }
        if nblocks == 0 {
            return;
        }
        let s = pipeline_samples(90_000);
        let mm: f64 = env("GLINT_VEDGE_BLOCK_MM", "1.016").parse().unwrap();
        let fresh = env("GLINT_VEDGE_FRESH", "0") == "1";
        let wts = def.tool_aware_weights(&tool, mm);
        let judge = def.tool_aware_weights(&tool, 0.254);
        let tscale: f64 = env("GLINT_VEDGE_TSCALE", &BLOCK_TEMPERATURE.to_string())
            .parse()
            .unwrap();
        let base = random_arrangement(&s, 300, 300, 2009);
        let shares = deal(&base, &[900; 100]);
        let sc = Schedule {
            sweeps: block_sweeps,
            restarts: env("GLINT_VEDGE_RESTARTS", "2").parse().unwrap(),
            t_start: schedule.t_start * tscale,
            t_end: schedule.t_end * tscale,
            ..schedule
        };
        let t = std::time::Instant::now();
        let picked: Vec<usize> = (0..nblocks).map(|k| k * 100 / nblocks).collect();
        /// One annealed block's figures: valleys, then T, E, C, I at 0.254 mm, and A_v.
        struct Figures([f64; 6]);
        let res: Vec<Figures> = picked
            .par_iter()
            .map(|&b| {
                let bs = if fresh {
                    seeded_samples(900, Some(5000 + b as u64))
                } else {
                    Samples {
                        slopes: shares[b]
                            .iter()
                            .map(|&i| [base.p[i as usize], base.q[i as usize]])
                            .collect(),
                    }
                };
                let a = no_progress(|p| anneal(&bs, 30, 30, &wts, &sc, 77 + b as u64, p)).unwrap();
                let j = energies(&a.field, &judge);
                Figures([
                    a.energies.v_count as f64,
                    j.t,
                    j.e,
                    j.c,
                    j.i,
                    av(&a.field, 0.254),
                ])
            })
            .collect();
        let mean = |k: usize| res.iter().map(|r| r.0[k]).sum::<f64>() / res.len() as f64;
        println!(
            "{nblocks} blocks of the 90k, sweeps {block_sweeps} tscale {tscale}: {:.1} s, A_v {:.4}, V per edge {:.4}, at 0.254 mm T per edge {:.4} E {:.5e} C {:.4} I {:.3e} (valleys per block {:?})",
            t.elapsed().as_secs_f64(),
            mean(5),
            mean(0) / 1800.0,
            mean(1) / 1800.0,
            mean(2),
            mean(3),
            mean(4),
            res.iter().map(|r| r.0[0]).collect::<Vec<_>>()
        );
    }
}
