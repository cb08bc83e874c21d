use super::*;
use crate::verify::detector::{Rim, SPECULAR_BIN_DEG};

const UP: [f64; 3] = [0.0, 0.0, 1.0];

fn sim_with(exit: SlopeGrid, hist: Vec<f64>) -> SimResult {
    let reflected = exit.total();
    let (n, extent) = (exit.n, exit.extent);
    SimResult {
        exit,
        rim: Rim::default(),
        odd: Exitant::zeros(n, extent),
        wall: vec![],
        wall_pixels: 0,
        reflected,
        multi_bounce_fraction: 0.25,
        absorbed: 0.0,
        masked: 0.0,
        truncated: 0.0,
        bounce_counts: vec![],
        specular_hist: hist,
        retro_hist: vec![],
        rays: 1,
    }
}

#[test]
fn angle_plane_point_matches_mirror_reflection() {
    for &(p, q) in &[(0.3, 0.0), (-0.2, 0.7), (1.5, -0.4), (0.0, -0.05)] {
        let n = DVec3::new(-p, -q, 1.0).normalize();
        let w = 2.0 * n.z * n - DVec3::Z;
        let th = w.z.acos().to_degrees();
        let ph = w.y.atan2(w.x);
        let got = angle_plane_point(p, q);
        assert!((got[0] - th * ph.cos()).abs() < 1e-9, "{p} {q} {got:?}");
        assert!((got[1] - th * ph.sin()).abs() < 1e-9, "{p} {q} {got:?}");
        let d = crate::verify::detector::direction_angle_point(w);
        assert!((d[0] - got[0]).abs() < 1e-9 && (d[1] - got[1]).abs() < 1e-9);
    }
}

#[test]
fn l1_and_w1_match_brute_force() {
    let n = 8;
    let mut a = SlopeGrid::zeros(n, 0.4);
    let mut b = SlopeGrid::zeros(n, 0.4);
    for k in 0..n * n {
        a.mass[k] = ((k * 7919) % 13) as f64;
        b.mass[k] = ((k * 104729) % 11) as f64 * 0.5;
    }
    let (ta, tb) = (a.total(), b.total());
    let mut brute = 0.0;
    for k in 0..n * n {
        brute += (a.mass[k] / ta - b.mass[k] / tb).abs();
    }
    let f = fidelity(&sim_with(a.clone(), vec![1.0]), &b, UP, 2.0).unwrap();
    assert!((f.l1 - brute).abs() < 1e-12);
    assert!(f.w1_deg > 0.0 && f.w1_exact_deg >= f.w1_deg - 1e-9);
    assert_eq!(f.multi_bounce_fraction, 0.25);
    assert_eq!(f.outside_fraction, 0.0);
    assert_eq!(f.reference_dropped, 0.0);
    // Identical (up to scale) distributions are at distance 0.
    let mut a2 = a.clone();
    a2.mass.iter_mut().for_each(|m| *m *= 3.0);
    let g = fidelity(&sim_with(a2, vec![1.0]), &a, UP, 2.0).unwrap();
    assert!(
        g.l1 < 1e-12 && g.w1_deg < 1e-9 && g.w1_exact_deg < 1e-9,
        "{g:?}"
    );
}

#[test]
fn w1_of_two_point_masses_is_their_angle_distance() {
    let n = 16;
    let mut a = SlopeGrid::zeros(n, 0.8);
    let mut b = SlopeGrid::zeros(n, 0.8);
    a.mass[5 * n + 10] = 1.0;
    b.mass[5 * n + 13] = 1.0;
    let (pa, qa) = a.center(10, 5);
    let (pb, qb) = b.center(13, 5);
    let (x, y) = (angle_plane_point(pa, qa), angle_plane_point(pb, qb));
    let d = (x[0] - y[0]).hypot(x[1] - y[1]);
    let f = fidelity(&sim_with(a, vec![1.0]), &b, UP, 2.0).unwrap();
    // Sliced W1 of two point masses = |d| · mean |cos| = |d| · 2/π; the exact one is d.
    let want = d * 2.0 / std::f64::consts::PI;
    assert!(
        (f.w1_deg - want).abs() < 1e-3 * want,
        "{} vs {want}",
        f.w1_deg
    );
    assert!(
        (f.w1_exact_deg - d).abs() < 1e-9 * d,
        "{} vs {d}",
        f.w1_exact_deg
    );
    assert!((f.l1 - 2.0).abs() < 1e-12);
    assert_eq!(f.support_energy, 0.0);
}

/// A smooth blob and the same blob shifted by whole cells: the exact W1 reads the shift,
/// the sliced one about 2/π of it (the "36 % low").
#[test]
fn a_pure_shift_reads_as_the_shift() {
    let n = 128;
    let blob = |c: f64| {
        let mut g = SlopeGrid::zeros(n, 0.4);
        for j in 0..n {
            for i in 0..n {
                let (p, q) = g.center(i, j);
                g.mass[j * n + i] =
                    (-((p - c).powi(2) + (q - 0.05).powi(2)) / (2.0 * 0.03f64.powi(2))).exp();
            }
        }
        g
    };
    let cell = 0.8 / n as f64;
    let (a, b) = (blob(-0.05), blob(-0.05 + 8.0 * cell));
    // The shift in the angle plane, measured between the two means.
    let mean = |g: &SlopeGrid| {
        let pts = angle_plane_points(g);
        let t: f64 = pts.iter().map(|x| x.1).sum();
        [
            pts.iter().map(|x| x.0[0] * x.1).sum::<f64>() / t,
            pts.iter().map(|x| x.0[1] * x.1).sum::<f64>() / t,
        ]
    };
    let (ma, mb) = (mean(&a), mean(&b));
    let shift = (ma[0] - mb[0]).hypot(ma[1] - mb[1]);
    let f = fidelity(&sim_with(a, vec![1.0]), &b, UP, 2.0).unwrap();
    assert!(
        (f.w1_exact_deg - shift).abs() < 0.05 * shift,
        "exact {} vs shift {shift}",
        f.w1_exact_deg
    );
    let ratio = f.w1_deg / shift;
    assert!((ratio - 2.0 / std::f64::consts::PI).abs() < 0.05, "{ratio}");
}

#[test]
fn light_beyond_the_grid_counts_in_l1_w1_and_the_outside_fraction() {
    let n = 16;
    let mut g = SlopeGrid::zeros(n, 0.2);
    g.mass[8 * n + 8] = 0.75;
    let mut sim = sim_with(g.clone(), vec![1.0]);
    // A quarter of the light left at 60° from vertical toward +x (far off the grid).
    let th = 60f64.to_radians();
    let d = DVec3::new(th.sin(), 0.0, th.cos());
    let x = crate::verify::detector::direction_angle_point(d);
    sim.rim.add(Rim::bin_of(x), x, 0.25);
    sim.reflected = 1.0;
    let f = fidelity(&sim, &g, UP, 2.0).unwrap();
    assert!((f.outside_fraction - 0.25).abs() < 1e-12);
    assert!((f.l1 - 0.5).abs() < 1e-12, "{}", f.l1);
    // The quarter must travel from ~60° back to the cell near the centre.
    let c = angle_plane_point(g.center(8, 8).0, g.center(8, 8).1);
    let want = 0.25 * (x[0] - c[0]).hypot(x[1] - c[1]);
    assert!(
        (f.w1_exact_deg - want).abs() < 1e-9,
        "{} vs {want}",
        f.w1_exact_deg
    );
    // Without the rim the old figures saw a perfect match.
    let f0 = fidelity(&sim_with(g.clone(), vec![1.0]), &g, UP, 2.0).unwrap();
    assert!(f0.l1 < 1e-12 && f0.w1_exact_deg < 1e-12);
}

#[test]
fn central_excess_is_measured_against_the_reference_in_the_same_cone() {
    let n = 64;
    let mut r = SlopeGrid::zeros(n, 0.4);
    // 10 % of the reference inside a 2° cone of reflection (slope < tan 1°), the rest far.
    let (i0, j0) = r.cell_of(0.001, 0.001).unwrap();
    r.mass[j0 * n + i0] = 0.1;
    r.mass[10 * n + 10] = 0.9;
    // The simulation puts 30 % of its light within 2° of specular.
    let mut hist = vec![0.0; HIST_BINS];
    hist[(1.0 / SPECULAR_BIN_DEG) as usize] = 0.3;
    hist[(20.0 / SPECULAR_BIN_DEG) as usize] = 0.7;
    let f = fidelity(&sim_with(r.clone(), hist), &r, UP, 2.0).unwrap();
    assert!((f.central_energy - 0.3).abs() < 1e-12);
    assert!((f.reference_central_energy - 0.1).abs() < 1e-12, "{f:?}");
    assert!((f.central_excess - 0.2).abs() < 1e-12);
}

#[test]
fn the_reference_view_is_the_reference_for_vertical_light_and_follows_a_tilted_one() {
    let n = 32;
    let mut r = SlopeGrid::zeros(n, 0.5);
    for k in 0..n * n {
        r.mass[k] = ((k * 31) % 7) as f64;
    }
    let v = reference_view(&r, [0.0, 0.0, 1.0]).unwrap();
    assert_eq!(v.exit.grid, r);
    assert_eq!(v.exit.rim.total(), 0.0);
    assert_eq!(v.dropped, 0.0);
    // A single facet direction under light 20° from vertical (towards +x): the mirror law.
    let mut one = SlopeGrid::zeros(n, 0.5);
    let (i, j) = one.cell_of(0.12, -0.07).unwrap();
    one.mass[j * n + i] = 1.0;
    let th = 20f64.to_radians();
    let l = DVec3::new(th.sin(), 0.0, th.cos());
    let v = reference_view(&one, l.to_array()).unwrap();
    let (p, q) = one.center(i, j);
    let nrm = DVec3::new(-p, -q, 1.0).normalize();
    let d = 2.0 * nrm.dot(l) * nrm - l;
    let k = 1.0 / (1.0 + d.z);
    let (ci, cj) = v.exit.grid.cell_of(-d.x * k, -d.y * k).unwrap();
    let got = v.exit.grid.mass[cj * n + ci] / v.exit.total();
    assert!(got > 0.5, "{got}");
    // Its projected-area share (n·l)/(n_z l_z).
    let share = nrm.dot(l) / (nrm.z * l.z);
    assert!(
        (v.exit.total() - share).abs() < 0.02 * share,
        "{} vs {share}",
        v.exit.total()
    );
    assert!(reference_view(&r, [0.0, 0.0, -1.0]).is_err());
}

#[test]
fn support_is_thresholded_and_dilated() {
    let n = 8;
    let mut r = SlopeGrid::zeros(n, 1.0);
    r.mass[3 * n + 3] = 1.0;
    r.mass[7 * n + 7] = 0.5e-3; // below 1e-3·max: not support
    let mask = support_mask(&r);
    for j in 0..n {
        for i in 0..n {
            let want = (2..=4).contains(&i) && (2..=4).contains(&j);
            assert_eq!(mask[j * n + i], want, "({i},{j})");
        }
    }
    let mut s = SlopeGrid::zeros(n, 1.0);
    s.mass[2 * n + 4] = 0.3; // inside (dilated)
    s.mass[0] = 0.1; // outside
    let mut sim = sim_with(s, vec![1.0]);
    // 0.1 more went beyond the grid.
    sim.rim.add(0, [0.0, 80.0], 0.1);
    sim.reflected = 0.5;
    let f = fidelity(&sim, &r, UP, 2.0).unwrap();
    assert!((f.support_energy - 0.3 / 0.5).abs() < 1e-12);
}

#[test]
fn bad_inputs_are_errors() {
    let a = SlopeGrid::zeros(8, 1.0);
    let mut b = SlopeGrid::zeros(8, 1.0);
    b.mass[3] = 1.0;
    assert!(matches!(
        fidelity(&sim_with(a.clone(), vec![]), &b, UP, 2.0),
        Err(FidelityError::Empty(_))
    ));
    let mut a1 = a.clone();
    a1.mass[1] = 1.0;
    assert!(matches!(
        fidelity(
            &sim_with(a1.clone(), vec![]),
            &SlopeGrid::zeros(4, 1.0),
            UP,
            2.0
        ),
        Err(FidelityError::BinningMismatch { .. })
    ));
    assert!(matches!(
        fidelity(&sim_with(a1.clone(), vec![]), &a, UP, 2.0),
        Err(FidelityError::Empty(_))
    ));
    assert!(fidelity(&sim_with(a1.clone(), vec![]), &b, UP, f64::NAN).is_err());
    assert!(fidelity(&sim_with(a1, vec![]), &b, [0.0, 0.0, 0.0], 2.0).is_err());
}
