#!/usr/bin/env python3
"""The peers' side of `glint bench peers` (issue 14): the same inputs glint measures itself
on, run through OpenCAMLib, Mitsuba 3 and NumPy on this machine, with the same thread count.

    peers.py WORK_DIR [SECTION ...]

SECTION is integrate, raytrace or dropcutter; all three when none is named (glint runs
the ray tracer alone between its own rounds of tracing).

`glint bench peers` writes WORK_DIR/peers.json (what to run, with how many threads) and the
inputs beside it, runs this script, then reads WORK_DIR/peers-out.json and the arrays this
script writes, and prints glint's rate against each peer's. Nothing is downloaded: the
packages come from the venv CI installs (.ci/run, target/ci-venv).

- Drop-cutter: OpenCAMLib's BatchDropCutter (OpenMP, kd-tree of the triangles under the
  cutter) on the tile's closed STL, with the project's cone: a CylConeCutter (flat tip of
  the tip diameter, then the cone), and for reference the sharp ConeCutter. Positions per
  second of `run()` alone (loading the STL and building the tree are not counted).
- Ray tracer: Mitsuba 3 (llvm_ad_rgb, CPU) on the periodic 3x3 facet mesh that
  .ci/mitsuba_check.py builds (rough conductor, Beckmann alpha = sqrt(2) sigma), a
  collimated normal beam on the central copy, up to `max_bounces` bounces, exit weights
  binned into a histogram by direction. Two ways of running the same loop, each after a
  warm-up run that compiles its kernels (so the timed run is a kernel-cache hit): one
  kernel per bounce (wavefront) and one fused kernel for the whole path. The faster one
  is Mitsuba's figure.
- Poisson / least squares: NumPy's real FFT (numpy.fft.rfft2 / irfft2) solve of the same
  periodic equations as src/design/integrate.rs, on the same 300x300 slope field.
"""
import json
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def best_time(fn, min_total_s=0.3, max_reps=200):
    """Fastest of repeated calls (at least 3, until `min_total_s` has passed)."""
    best, total, reps = math.inf, 0.0, 0
    while reps < 3 or (total < min_total_s and reps < max_reps):
        t = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t
        best, total, reps = min(best, dt), total + dt, reps + 1
    return best, out


# ---------------------------------------------------------------------------------------
# OpenCAMLib

def read_stl(path):
    """Binary STL -> (n, 3, 3) float64 triangle corners."""
    b = open(path, "rb").read()
    n = int.from_bytes(b[80:84], "little")
    rec = np.frombuffer(b[84:84 + 50 * n],
                        dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return rec["v"].astype(np.float64)


def dropcutter(cfg, work, threads):
    import opencamlib as ocl
    tris = read_stl(os.path.join(work, cfg["stl"]))
    surf = ocl.STLSurf()
    for t in tris:
        surf.addTriangle(ocl.Triangle(ocl.Point(*t[0]), ocl.Point(*t[1]), ocl.Point(*t[2])))
    xy = np.fromfile(os.path.join(work, cfg["positions"]), dtype="<f8").reshape(-1, 2)
    half = math.radians(cfg["included_angle_deg"] / 2.0)
    d = cfg["diameter_mm"]
    zmin = float(tris[:, :, 2].min()) - 1.0
    out = {"triangles": int(len(tris)), "positions": int(len(xy)), "threads": threads,
           "version": ocl.version()}
    for name, cutter in [
        ("cylcone", ocl.CylConeCutter(cfg["tip_diameter_mm"], d, half)),
        ("cone", ocl.ConeCutter(d, half, cfg["flute_length_mm"])),
    ]:
        bdc = ocl.BatchDropCutter()
        bdc.setSTL(surf)
        bdc.setCutter(cutter)
        bdc.setThreads(threads)
        for x, y in xy:
            bdc.appendPoint(ocl.CLPoint(float(x), float(y), zmin))
        t = time.perf_counter()
        bdc.run()
        dt = time.perf_counter() - t
        z = np.array([p.z for p in bdc.getCLPoints()], dtype="<f8")
        z.tofile(os.path.join(work, f"ocl_{name}_z.f64"))
        out[name] = {"seconds": dt, "positions_per_s": len(xy) / dt,
                     "z": f"ocl_{name}_z.f64", "cutter": str(cutter).splitlines()[0]}
    return out


# ---------------------------------------------------------------------------------------
# Mitsuba 3

def raytrace(cfg, work, threads):
    sys.path.insert(0, HERE)
    import mitsuba_check as mc
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import drjit as dr
    dr.set_thread_count(threads)
    d = json.load(open(os.path.join(work, cfg["designed"])))
    V, F = mc.facet_mesh(d)
    period = (d["w"] * d["facet_size_mm"], d["h"] * d["facet_size_mm"])
    ply = os.path.join(work, "tile.ply")
    mc.write_ply(ply, V, F)
    scene = mc.tile_scene(mi, ply, period, cfg["beckmann_alpha"], cfg["ior"])
    top = float(V[:, 2].max())
    rays, bounces, bins = cfg["rays"], cfg["max_bounces"], 256

    def paths(seed, fused):
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(seed, rays)
        o = mi.Point3f(sampler.next_1d() * period[0], sampler.next_1d() * period[1], top + 1.0)
        ray = mi.Ray3f(o, mi.Vector3f(0.0, 0.0, -1.0))
        throughput = mi.Float(1.0)
        active = mi.Bool(True)
        hist = dr.zeros(mi.Float, bins * bins)
        escaped = mi.Float(0.0)
        for bounce in range(bounces + 1):
            si = scene.ray_intersect(ray, active)
            valid = si.is_valid()
            out = active & ~valid
            # Exit direction -> a cell of the parabolic map glint bins into.
            k = 1.0 / (1.0 + ray.d.z)
            i = mi.UInt32(dr.clip((ray.d.x * k + 1.0) * 0.5 * bins, 0, bins - 1))
            j = mi.UInt32(dr.clip((ray.d.y * k + 1.0) * 0.5 * bins, 0, bins - 1))
            dr.scatter_reduce(dr.ReduceOp.Add, hist, throughput, j * bins + i, out)
            escaped += dr.select(out, throughput, 0.0)
            active &= valid & (mi.Frame3f.cos_theta(si.wi) > 0)
            if bounce == bounces:
                break
            bsdf = si.bsdf(ray)
            bs, w = bsdf.sample(mi.BSDFContext(), si, sampler.next_1d(active),
                                sampler.next_2d(active), active)
            throughput = throughput * w[0]
            active &= w[0] > 0
            ray = si.spawn_ray(si.to_world(bs.wo))
            if not fused:
                dr.eval(ray, throughput, active, escaped, hist)
                sampler.schedule_state()
        dr.eval(escaped, hist)
        return float(np.asarray(dr.sum(escaped)).sum()) / rays

    out = {"triangles": int(len(F)), "rays": rays, "max_bounces": bounces,
           "threads": threads, "version": mi.__version__}
    for name, fused in [("wavefront", False), ("fused", True)]:
        paths(1, fused)  # compiles the kernels
        # The fastest of `runs` timed runs, as glint's side is timed.
        best = None
        for _ in range(cfg.get("runs", 1)):
            t, c = time.perf_counter(), time.process_time()
            reflected = paths(cfg["seed"], fused)
            dt, cpu = time.perf_counter() - t, time.process_time() - c
            if best is None or dt < best[0]:
                best = (dt, cpu, reflected)
        dt, cpu, reflected = best
        out[name] = {"seconds": dt, "cpu_seconds": cpu, "paths_per_s": rays / dt,
                     "reflected": reflected}
    os.remove(ply)
    return out


# ---------------------------------------------------------------------------------------
# NumPy

def neg_laplacian_solve(rhs):
    """Periodic (-Laplacian) z = rhs by the real 2-D FFT, mean z = 0 (integrate.rs)."""
    h, w = rhs.shape
    lam = ((2.0 - 2.0 * np.cos(2.0 * np.pi * np.arange(w // 2 + 1) / w))[None, :]
           + (2.0 - 2.0 * np.cos(2.0 * np.pi * np.arange(h) / h))[:, None])
    lam[0, 0] = 1.0
    d = np.fft.rfft2(rhs) / lam
    d[0, 0] = 0.0
    return np.fft.irfft2(d, s=rhs.shape)


def poisson(p, q):
    """Paper eq. 5-6 as integrate.rs::poisson: 1/4, 1/2, 1/4 smoothed slopes, central
    differences, 5-point Laplacian."""
    gx = 0.25 * np.roll(p, 1, 1) + 0.5 * p + 0.25 * np.roll(p, -1, 1)
    gy = 0.25 * np.roll(q, 1, 0) + 0.5 * q + 0.25 * np.roll(q, -1, 0)
    div = 0.5 * (np.roll(gx, -1, 1) - np.roll(gx, 1, 1)) + 0.5 * (np.roll(gy, -1, 0) - np.roll(gy, 1, 0))
    return neg_laplacian_solve(-div)


def least_squares(p, q):
    """Edge-midpoint least squares as integrate.rs::least_squares."""
    gx = 0.5 * (p + np.roll(p, -1, 1))
    gy = 0.5 * (q + np.roll(q, -1, 0))
    rhs = np.roll(gx, 1, 1) - gx + np.roll(gy, 1, 0) - gy
    return neg_laplacian_solve(rhs)


def integrate(cfg, work):
    w, h = cfg["w"], cfg["h"]
    pq = np.fromfile(os.path.join(work, cfg["slopes"]), dtype="<f8").reshape(2, h, w)
    out = {"w": w, "h": h, "threads": 1, "version": np.__version__}
    for name, fn in [("poisson", poisson), ("least_squares", least_squares)]:
        dt, z = best_time(lambda: fn(pq[0], pq[1]))
        (z - z.min()).astype("<f8").tofile(os.path.join(work, f"numpy_{name}.f64"))
        out[name] = {"seconds": dt, "z": f"numpy_{name}.f64"}
    return out


def main():
    work = sys.argv[1]
    only = sys.argv[2:]
    cfg = json.load(open(os.path.join(work, "peers.json")))
    threads = cfg["threads"]
    out = {}
    # The quick ones first, nearest in time to glint's own measurements.
    for key, run in [("integrate", lambda: integrate(cfg["integrate"], work)),
                     ("raytrace", lambda: raytrace(cfg["raytrace"], work, threads)),
                     ("dropcutter", lambda: dropcutter(cfg["dropcutter"], work, threads))]:
        if only and key not in only:
            continue
        t = time.perf_counter()
        out[key] = run()
        print(f"peers.py: {key} done in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    with open(os.path.join(work, "peers-out.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
