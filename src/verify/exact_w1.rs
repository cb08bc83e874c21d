//! Exact Wasserstein-1 between small weighted point sets in the plane.

use crate::transport::Weighted;

/// Exact W1 (Euclidean ground distance) between two weighted point sets, each normalised
/// to mass 1: successive shortest paths on the bipartite transport graph with Dijkstra on
/// reduced costs (dense, O((n+m)²) per augmentation). Meant for a few hundred points.
pub fn exact_w1(a: &[Weighted], b: &[Weighted]) -> f64 {
    let (ta, tb): (f64, f64) = (a.iter().map(|x| x.1).sum(), b.iter().map(|x| x.1).sum());
    if ta <= 0.0 || tb <= 0.0 {
        return 0.0;
    }
    let (na, nb) = (a.len(), b.len());
    let cost = |i: usize, j: usize| {
        let (x, y) = (a[i].0, b[j].0);
        (x[0] - y[0]).hypot(x[1] - y[1])
    };
    let mut supply: Vec<f64> = a.iter().map(|x| x.1 / ta).collect();
    let mut demand: Vec<f64> = b.iter().map(|x| x.1 / tb).collect();
    let mut flow = vec![0.0; na * nb];
    // Potentials: sources 0..na, sinks na..na+nb.
    let mut pot = vec![0.0; na + nb];
    let eps = 1e-13;
    let mut total = 0.0;
    let mut dist = vec![0.0; na + nb];
    let mut prev = vec![usize::MAX; na + nb];
    let mut done = vec![false; na + nb];
    for _ in 0..(4 * (na + nb) * (na + nb) + 16) {
        if supply.iter().all(|&s| s <= eps) || demand.iter().all(|&d| d <= eps) {
            break;
        }
        dist.iter_mut().for_each(|d| *d = f64::INFINITY);
        prev.iter_mut().for_each(|p| *p = usize::MAX);
        done.iter_mut().for_each(|d| *d = false);
        for i in 0..na {
            if supply[i] > eps {
                dist[i] = 0.0;
            }
        }
        // Dense Dijkstra over reduced costs c + π(u) − π(v) ≥ 0.
        let mut target = usize::MAX;
        loop {
            let mut u = usize::MAX;
            let mut best = f64::INFINITY;
            for (v, &d) in dist.iter().enumerate() {
                if !done[v] && d < best {
                    best = d;
                    u = v;
                }
            }
            if u == usize::MAX {
                break;
            }
            done[u] = true;
            if u >= na && demand[u - na] > eps {
                target = u;
                break;
            }
            if u < na {
                for j in 0..nb {
                    let v = na + j;
                    if done[v] {
                        continue;
                    }
                    let rc = (cost(u, j) + pot[u] - pot[v]).max(0.0);
                    if best + rc < dist[v] {
                        dist[v] = best + rc;
                        prev[v] = u;
                    }
                }
            } else {
                let j = u - na;
                for i in 0..na {
                    if done[i] || flow[i * nb + j] <= eps {
                        continue;
                    }
                    let rc = (-cost(i, j) + pot[u] - pot[i]).max(0.0);
                    if best + rc < dist[i] {
                        dist[i] = best + rc;
                        prev[i] = u;
                    }
                }
            }
        }
        if target == usize::MAX {
            break;
        }
        let dt = dist[target];
        for v in 0..na + nb {
            pot[v] += dist[v].min(dt);
        }
        // Bottleneck along the path (sink ← … ← source).
        let mut amount = demand[target - na];
        let mut v = target;
        while prev[v] != usize::MAX {
            let u = prev[v];
            if u >= na {
                amount = amount.min(flow[v * nb + (u - na)]);
            }
            v = u;
        }
        amount = amount.min(supply[v]);
        supply[v] -= amount;
        demand[target - na] -= amount;
        let mut v = target;
        while prev[v] != usize::MAX {
            let u = prev[v];
            if u < na {
                flow[u * nb + (v - na)] += amount;
                total += amount * cost(u, v - na);
            } else {
                flow[v * nb + (u - na)] -= amount;
                total -= amount * cost(v, u - na);
            }
            v = u;
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::sliced_w1;

    #[test]
    fn exact_w1_matches_brute_force_matching_and_the_1d_formula() {
        // Equal-weight sets of equal size: W1 = the cheapest perfect matching / n.
        let mut rng_state = 12345u64;
        let mut rnd = || {
            rng_state = rng_state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng_state >> 11) as f64 / (1u64 << 53) as f64 * 10.0
        };
        for _ in 0..5 {
            let n = 5;
            let a: Vec<Weighted> = (0..n).map(|_| ([rnd(), rnd()], 1.0)).collect();
            let b: Vec<Weighted> = (0..n).map(|_| ([rnd(), rnd()], 2.0)).collect();
            let mut perm: Vec<usize> = (0..n).collect();
            let mut best = f64::INFINITY;
            // Heap's algorithm over all permutations.
            fn heap(k: usize, perm: &mut Vec<usize>, f: &mut dyn FnMut(&[usize])) {
                if k == 1 {
                    f(perm);
                    return;
                }
                for i in 0..k {
                    heap(k - 1, perm, f);
                    if k.is_multiple_of(2) {
                        perm.swap(i, k - 1);
                    } else {
                        perm.swap(0, k - 1);
                    }
                }
            }
            heap(n, &mut perm, &mut |p: &[usize]| {
                let c: f64 = (0..n)
                    .map(|i| (a[i].0[0] - b[p[i]].0[0]).hypot(a[i].0[1] - b[p[i]].0[1]))
                    .sum();
                best = best.min(c / n as f64);
            });
            let got = exact_w1(&a, &b);
            assert!((got - best).abs() < 1e-9, "{got} vs {best}");
            assert!(sliced_w1(&a, &b, 128) <= got + 1e-9);
        }
        // Unequal weights on a line: the 1-D CDF formula is exact.
        let a: Vec<Weighted> = vec![([0.0, 0.0], 0.2), ([1.0, 0.0], 0.5), ([4.0, 0.0], 0.3)];
        let b: Vec<Weighted> = vec![([0.5, 0.0], 0.6), ([3.0, 0.0], 0.1), ([6.0, 0.0], 0.3)];
        let mut a1: Vec<(f64, f64)> = a.iter().map(|x| (x.0[0], x.1)).collect();
        let mut b1: Vec<(f64, f64)> = b.iter().map(|x| (x.0[0], x.1)).collect();
        let want = crate::transport::w1_1d(&mut a1, &mut b1);
        assert!((exact_w1(&a, &b) - want).abs() < 1e-9);
    }
}
