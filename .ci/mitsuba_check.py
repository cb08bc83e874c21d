#!/usr/bin/env python3
"""Cross-check glint's virtual gonioreflectometer with Mitsuba 3 (issue 11).

For every tile that `glint export-sim` wrote, trace the designed-surface mesh and the
as-milled mesh with Mitsuba 3 (variant llvm_ad_rgb, on the CPU): a periodic 3x3 copy of
the tile, a two-sided rough conductor with a Beckmann distribution of alpha = sqrt(2) *
sigma (the base lobe glint samples), the tile's complex IOR, a collimated beam normal to
the tile falling on the central copy, up to glint's bounce count. Bin where the light
leaves exactly as glint does (its fidelity grid plus the rim beyond it) and compare with
glint's `simulate` / `simulate-milled`: the exact W1 (optimal transport with POT, in
degrees of the angle plane) must be <= 0.1 deg designed and <= 0.2 deg as-milled.

    mitsuba_check.py EXPORT_DIR [--rays N] [--seed S] [--json OUT]

A tile whose export is byte-identical to one already traced (a panel's repeated tiles),
names aside, takes that tile's figures instead of being traced again: the trace is seeded,
so it could only repeat them.

The pieces are reusable (a later issue benchmarks glint's tracer against Mitsuba on the
same mesh): facet_mesh / raster_mesh build the meshes glint traces, write_ply stores them,
tile_scene makes the 3x3 scene, trace returns the exit directions, weights and paths per
second, and bin_exitant / exact_w1_deg compare distributions.
"""
import argparse
import hashlib
import json
import math
import os
import struct
import sys
import tempfile
import time

import numpy as np

W1_DESIGNED_DEG = 0.1
W1_MILLED_DEG = 0.2
# Fine cells merged per side for the exact W1 (glint's grid is 256^2: 64^2 blocks).
BLOCK = 4


# ---------------------------------------------------------------------------------------
# Meshes: the surfaces exactly as glint's tracer sees them (src/verify/surfaces.rs).

def facet_mesh(d):
    """Facet field -> (V, F): one quad per facet (its plane), and a vertical wall on each
    facet's +x and +y edge where it does not meet its (periodic) neighbour's plane."""
    w, h, s = d["w"], d["h"], d["facet_size_mm"]
    p = np.asarray(d["p"]).reshape(h, w)
    q = np.asarray(d["q"]).reshape(h, w)
    z = np.asarray(d["z_mm"]).reshape(h, w)

    def plane(x, y, X, Y):
        return z[y, x] + p[y, x] * (X - (x + 0.5) * s) + q[y, x] * (Y - (y + 0.5) * s)

    V, F = [], []

    def tri(a, b, c, want=(0.0, 0.0, 1.0)):
        # Wound so that the front face looks along `want` (into the open air): the
        # surface is the top of a solid, and a ray that reaches a back face is inside it.
        n = np.cross(np.subtract(b, a), np.subtract(c, a))
        if np.dot(n, want) < 0:
            b, c = c, b
        k = len(V)
        V.extend([a, b, c])
        F.append([k, k + 1, k + 2])

    def wall(e0, e1, a0, a1, b0, b1, out):
        # Wall in the vertical plane through edge e0 -> e1 (xy points), between the two
        # planes' heights a (this facet) and b (the neighbour on the `out` side) at the
        # ends. Where this facet is higher the wall's open side faces `out`, else back.
        d0, d1 = a0 - b0, a1 - b1
        P = lambda e, zz: (e[0], e[1], zz)
        side = lambda dd: tuple(np.sign(dd) * np.asarray(out))
        if abs(d0) < 1e-12 and abs(d1) < 1e-12:
            return
        if d0 * d1 >= 0:
            tri(P(e0, a0), P(e1, a1), P(e1, b1), side(d0 + d1))
            tri(P(e0, a0), P(e1, b1), P(e0, b0), side(d0 + d1))
        else:
            t = d0 / (d0 - d1)
            c = (e0[0] + t * (e1[0] - e0[0]), e0[1] + t * (e1[1] - e0[1]))
            zc = a0 + t * (a1 - a0)
            tri(P(e0, a0), P(c, zc), P(e0, b0), side(d0))
            tri(P(c, zc), P(e1, a1), P(e1, b1), side(d1))

    for y in range(h):
        for x in range(w):
            x0, x1, y0, y1 = x * s, (x + 1) * s, y * s, (y + 1) * s
            c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
            zz = [plane(x, y, *v) for v in c]
            tri((*c[0], zz[0]), (*c[1], zz[1]), (*c[2], zz[2]))
            tri((*c[0], zz[0]), (*c[2], zz[2]), (*c[3], zz[3]))
            # +x edge: neighbour (x+1, y), wrapped; its plane is evaluated at the shared
            # edge in its own (unwrapped) position.
            xn = (x + 1) % w
            shift = w * s if x + 1 == w else 0.0
            bn = lambda Y: plane(xn, y, x1 - shift, Y)
            wall((x1, y0), (x1, y1), zz[1], zz[2], bn(y0), bn(y1), (1.0, 0.0, 0.0))
            yn = (y + 1) % h
            shift = h * s if y + 1 == h else 0.0
            bm = lambda X: plane(x, yn, X, y1 - shift)
            wall((x0, y1), (x1, y1), zz[3], zz[2], bm(x0), bm(x1), (0.0, 1.0, 0.0))
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def raster_mesh(head, z):
    """One period of a height raster -> (V, F): (nx+1) x (ny+1) vertices with the heights
    wrapped, two triangles per cell along the (i, j)-(i+1, j+1) diagonal."""
    nx, ny, dx, dy = head["nx"], head["ny"], head["dx_mm"], head["dy_mm"]
    z = np.asarray(z, dtype=np.float64).reshape(ny, nx)
    jj, ii = np.meshgrid(np.arange(ny + 1), np.arange(nx + 1), indexing="ij")
    V = np.stack([ii * dx, jj * dy, z[jj % ny, ii % nx]], axis=-1).reshape(-1, 3)
    idx = lambda i, j: j * (nx + 1) + i
    ci, cj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    ci, cj = ci.ravel(), cj.ravel()
    lower = np.stack([idx(ci, cj), idx(ci + 1, cj), idx(ci + 1, cj + 1)], axis=-1)
    upper = np.stack([idx(ci, cj), idx(ci + 1, cj + 1), idx(ci, cj + 1)], axis=-1)
    return V, np.concatenate([lower, upper]).astype(np.int64)


def write_ply(path, V, F):
    """Binary little-endian PLY (float32 vertices, int32 faces), no normals."""
    with open(path, "wb") as f:
        f.write(("ply\nformat binary_little_endian 1.0\n"
                 f"element vertex {len(V)}\nproperty float x\nproperty float y\n"
                 f"property float z\nelement face {len(F)}\n"
                 "property list uchar int vertex_indices\nend_header\n").encode())
        f.write(np.asarray(V, dtype="<f4").tobytes())
        rec = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
        rec["n"] = 3
        rec["i"] = F
        f.write(rec.tobytes())


# ---------------------------------------------------------------------------------------
# Mitsuba: the scene and the tracer.

def tile_scene(mi, ply, period, alpha, ior):
    """A periodic 3x3 copy of the tile (one shared BVH, nine instances), a rough conductor
    (Beckmann alpha, visible-normal sampling) on the front faces only, flat face normals.
    One-sided on purpose: single-precision ray offsets let a few rays slip behind a face
    near an edge; there they are inside the solid and must die, not reflect out."""
    def translate(v):
        try:
            return mi.ScalarTransform4f().translate(v)
        except TypeError:
            return mi.ScalarTransform4f.translate(v)

    scene = {
        "type": "scene",
        "tile": {
            "type": "shapegroup",
            "mesh": {
                "type": "ply",
                "filename": ply,
                "face_normals": True,
                "bsdf": {
                    "type": "roughconductor",
                    "distribution": "beckmann",
                    "alpha": alpha,
                    "sample_visible": True,
                    "eta": ior[0],
                    "k": ior[1],
                },
            },
        },
    }
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            scene[f"copy_{a + 1}{b + 1}"] = {
                "type": "instance",
                "shapegroup": {"type": "ref", "id": "tile"},
                "to_world": translate([a * period[0], b * period[1], 0.0]),
            }
    return mi.load_dict(scene)


def trace(mi, dr, scene, period, top, rays, max_bounces, seed, light=(0.0, 0.0, 1.0)):
    """Shoot `rays` rays of a collimated beam (from `light`) at the central copy; return
    (exit directions (k, 3), weights (k,), truncated energy per ray, energy per ray that
    reached a back face (leaked behind the surface), paths per second)."""
    rng = np.random.default_rng(seed)
    ox = rng.random(rays) * period[0]
    oy = rng.random(rays) * period[1]
    l = np.asarray(light, dtype=np.float64)
    l = l / np.linalg.norm(l)
    # Start above the tile along the beam.
    lift = (top + 1.0) / l[2]
    o = mi.Point3f(mi.Float(ox + lift * l[0]), mi.Float(oy + lift * l[1]),
                   mi.Float(np.full(rays, lift * l[2])))
    d = mi.Vector3f(*(mi.Float(np.full(rays, -c)) for c in l))
    ray = mi.Ray3f(o, d)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, rays)
    throughput = mi.Float(np.ones(rays))
    active = mi.Bool(np.ones(rays, dtype=bool))
    dirs, weights = [], []
    leaked = 0.0
    t0 = time.time()
    for bounce in range(max_bounces + 1):
        # Evaluate each wavefront step once (a lazily built expression would otherwise
        # be re-traced by every array read below).
        si = scene.ray_intersect(ray, active)
        valid = si.is_valid()
        dr.eval(si, valid)
        escaped = active & ~valid
        dr.eval(escaped)
        e = np.asarray(escaped)
        if e.any():
            d = np.stack([np.asarray(ray.d.x), np.asarray(ray.d.y), np.asarray(ray.d.z)], -1)
            dirs.append(d[e])
            weights.append(np.asarray(throughput)[e])
        active = active & valid
        back = active & (mi.Frame3f.cos_theta(si.wi) <= 0)
        leaked += float(np.sum(np.asarray(throughput)[np.asarray(back)]))
        active = active & ~back
        if bounce == max_bounces:
            break
        bsdf = si.bsdf(ray)
        bs, w = bsdf.sample(mi.BSDFContext(), si, sampler.next_1d(active),
                            sampler.next_2d(active), active)
        throughput = throughput * w[0]
        active = active & (w[0] > 0)
        ray = si.spawn_ray(si.to_world(bs.wo))
        dr.eval(ray, throughput, active)
        sampler.schedule_state()
        dr.eval()
    truncated = float(np.sum(np.asarray(throughput)[np.asarray(active)])) / rays
    dt = time.time() - t0
    return (np.concatenate(dirs) if dirs else np.zeros((0, 3)),
            np.concatenate(weights) if weights else np.zeros(0),
            truncated, leaked / rays, rays / dt)


# ---------------------------------------------------------------------------------------
# glint's binning (src/verify/detector.rs) and the distances.

def angle_points(d):
    r = np.hypot(d[:, 0], d[:, 1])
    th = np.degrees(np.arccos(np.clip(d[:, 2], -1.0, 1.0)))
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(r > 0, th / r, 0.0)
    return np.stack([d[:, 0] * k, d[:, 1] * k], -1)


def bin_exitant(d, w, grid, rim, rays):
    """Exit directions -> (grid masses (n*n), rim masses, rim moments), per ray."""
    n, ext = grid["n"], grid["extent"]
    cell = 2.0 * ext / n
    k = 1.0 / (1.0 + d[:, 2])
    fi = (-d[:, 0] * k + ext) / cell
    fj = (-d[:, 1] * k + ext) / cell
    on = (fi >= 0) & (fj >= 0) & (fi < n) & (fj < n) & (d[:, 2] > -1)
    g = np.zeros(n * n)
    np.add.at(g, (fj[on].astype(int) * n + fi[on].astype(int)), w[on])
    x = angle_points(d[~on])
    th = np.hypot(x[:, 0], x[:, 1])
    ring = np.minimum((th / rim["ring_deg"]).astype(int), rim["rings"] - 1)
    phi = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)
    sector = np.minimum((phi / (2 * np.pi) * rim["sectors"]).astype(int), rim["sectors"] - 1)
    b = ring * rim["sectors"] + sector
    rm = np.zeros(rim["sectors"] * rim["rings"])
    mom = np.zeros((rim["sectors"] * rim["rings"], 2))
    np.add.at(rm, b, w[~on])
    np.add.at(mom, b, w[~on, None] * x)
    return g / rays, rm / rays, mom / rays


def points(g, rm, mom, grid):
    """Weighted angle-plane points: BLOCK x BLOCK cell blocks at their mass-weighted
    centroids (cells at their centres), and every rim bin at its centroid."""
    n, ext = grid["n"], grid["extent"]
    cell = 2.0 * ext / n
    c = -ext + (np.arange(n) + 0.5) * cell
    P, Q = np.meshgrid(c, c, indexing="xy")
    r = np.hypot(P, Q)
    th = 2.0 * np.degrees(np.arctan(r))
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(r > 0, th / r, 0.0)
    X, Y = -P * k, -Q * k
    g = np.asarray(g).reshape(n, n)
    nb = -(-n // BLOCK)
    pts, wts = [], []
    bi = np.arange(n) // BLOCK
    B = bi[:, None] * nb + bi[None, :]
    m = np.bincount(B.ravel(), g.ravel(), nb * nb)
    mx = np.bincount(B.ravel(), (g * X).ravel(), nb * nb)
    my = np.bincount(B.ravel(), (g * Y).ravel(), nb * nb)
    keep = m > 0
    pts.append(np.stack([mx[keep] / m[keep], my[keep] / m[keep]], -1))
    wts.append(m[keep])
    rm, mom = np.asarray(rm), np.asarray(mom).reshape(-1, 2)
    keep = rm > 0
    pts.append(mom[keep] / rm[keep, None])
    wts.append(rm[keep])
    return np.concatenate(pts), np.concatenate(wts)


def exact_w1_deg(a, b):
    """Exact W1 between two weighted point sets (each normalised), Euclidean cost."""
    import ot
    (pa, wa), (pb, wb) = a, b
    M = np.sqrt(((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1))
    return float(ot.emd2(wa / wa.sum(), wb / wb.sum(), M, numItermax=10_000_000))


def l1(a, b):
    (ga, ra), (gb, rb) = a, b
    ta, tb = ga.sum() + ra.sum(), gb.sum() + rb.sum()
    return float(np.abs(ga / ta - gb / tb).sum() + np.abs(ra / ta - rb / tb).sum())


def glint_exitant(s, odd=False):
    pre = "odd_" if odd else ""
    return (np.asarray(s[pre + "grid_mass"]), np.asarray(s[pre + "rim_mass"]),
            np.asarray(s[pre + "rim_moment"]))


# ---------------------------------------------------------------------------------------

def check_tile(mi, dr, tile_dir, rays, seed, work):
    g = json.load(open(os.path.join(tile_dir, "glint.json")))
    grid, rim, mat = g["grid"], g["rim"], g["material"]
    rows = []
    for which in ("designed", "milled"):
        s = g[which]
        if s is None:
            continue
        t0 = time.time()
        if which == "designed":
            d = json.load(open(os.path.join(tile_dir, "designed.json")))
            V, F = facet_mesh(d)
            period = (d["w"] * d["facet_size_mm"], d["h"] * d["facet_size_mm"])
        else:
            head = json.load(open(os.path.join(tile_dir, "milled.json")))
            z = np.fromfile(os.path.join(tile_dir, "milled.f32"), dtype="<f4")
            V, F = raster_mesh(head, z)
            period = (head["nx"] * head["dx_mm"], head["ny"] * head["dy_mm"])
        ply = os.path.join(work, f"{g['project']}-{g['tile']}-{which}.ply")
        write_ply(ply, V, F)
        scene = tile_scene(mi, ply, period, mat["beckmann_alpha"], mat["ior"])
        t_scene = time.time() - t0
        dirs, wts, truncated, leaked, pps = trace(mi, dr, scene, period, float(V[:, 2].max()), rays,
                                          g["max_bounces"], seed, g["light"])
        mg, mr, mm = bin_exitant(dirs, wts, grid, rim, rays)
        gg, gr, gm = glint_exitant(s)
        og, orr, om = glint_exitant(s, odd=True)
        w1 = exact_w1_deg(points(mg, mr, mm, grid), points(gg, gr, gm, grid))
        # glint against itself: its odd and even ray blocks (N/2 rays each).
        w1_self = exact_w1_deg(points(og, orr, om, grid),
                               points(gg - og, gr - orr, gm - om, grid))
        limit = W1_DESIGNED_DEG if which == "designed" else W1_MILLED_DEG
        rows.append({
            "project": g["project"], "tile": g["tile"], "surface": which,
            "triangles": int(len(F)), "w1_exact_deg": w1, "limit_deg": limit,
            "glint_halves_w1_deg": w1_self, "l1": l1((mg, mr), (gg, gr)),
            "glint_l1_noise_floor": s["fidelity"]["l1_noise_floor"],
            "reflected_mitsuba": float(wts.sum() / rays), "reflected_glint": s["reflected"],
            "outside_mitsuba": float(mr.sum() / max(mg.sum() + mr.sum(), 1e-300)),
            "outside_glint": s["fidelity"]["outside_fraction"],
            "mitsuba_leaked": leaked, "mitsuba_paths_per_s": pps, "scene_s": t_scene, "ok": w1 <= limit,
        })
        os.remove(ply)
    return rows


def export_digest(tile_dir):
    """BLAKE2 of everything `check_tile` reads from a tile's export except its names.

    A panel repeats tiles (`ring-1b` is `ring-1`): their exports are byte-identical, and the
    trace is seeded, so tracing the copy again would only repeat the same figures."""
    h = hashlib.blake2b(digest_size=16)
    g = json.load(open(os.path.join(tile_dir, "glint.json")))
    g.pop("project", None)
    g.pop("tile", None)
    h.update(json.dumps(g, sort_keys=True).encode())
    for name in ("designed.json", "milled.json", "milled.f32"):
        path = os.path.join(tile_dir, name)
        h.update(name.encode())
        if os.path.exists(path):
            with open(path, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
    return h.hexdigest()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export_dir")
    ap.add_argument("--rays", type=int, default=400_000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", help="write the table as JSON here")
    a = ap.parse_args()
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import drjit as dr
    tiles = sorted(os.path.join(r, t) for r, ds, fs in os.walk(a.export_dir)
                   for t in ds if os.path.exists(os.path.join(r, t, "glint.json")))
    if not tiles:
        print(f"no exported tiles under {a.export_dir}")
        return 1
    rows = []
    traced = {}  # export digest -> (project/tile, rows) of the first tile with that export
    with tempfile.TemporaryDirectory() as work:
        for t in tiles:
            key = export_digest(t)
            if key in traced:
                first, first_rows = traced[key]
                g = json.load(open(os.path.join(t, "glint.json")))
                for r in first_rows:
                    rows.append(dict(r, project=g["project"], tile=g["tile"], same_as=first))
                continue
            tile_rows = check_tile(mi, dr, t, a.rays, a.seed, work)
            if tile_rows:
                traced[key] = (tile_rows[0]["project"] + "/" + tile_rows[0]["tile"], tile_rows)
            rows.extend(tile_rows)
    print(f"{'project/tile':22} {'surface':8} {'tris':>9} {'W1 exact':>9} {'limit':>6} "
          f"{'glint½':>7} {'L1':>6} {'floor':>6} {'refl M/g':>13} {'out M/g':>15} {'leaked':>7} {'Mpaths/s':>8}")
    for r in rows:
        print(f"{r['project'] + '/' + r['tile']:22} {r['surface']:8} {r['triangles']:9d} "
              f"{r['w1_exact_deg']:8.4f}° {r['limit_deg']:5.2f}° {r['glint_halves_w1_deg']:6.4f}° "
              f"{r['l1']:6.3f} {r['glint_l1_noise_floor']:6.3f} {r['reflected_mitsuba']:6.4f}/{r['reflected_glint']:6.4f} "
              f"{r['outside_mitsuba']:7.4f}/{r['outside_glint']:7.4f} "
              f"{r['mitsuba_leaked']:.1e} {r['mitsuba_paths_per_s'] / 1e6:8.2f} "
              f"{'ok' if r['ok'] else 'FAIL'}"
              + (f" (export identical to {r['same_as']}: not traced again)" if "same_as" in r else ""))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    failed = [r for r in rows if not r["ok"]]
    print(f"{len(rows) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
