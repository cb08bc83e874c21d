#!/usr/bin/env python3
"""Write synthetic.binary: a small MERL-format BRDF made from an analytic lobe.

MERL .binary layout (Matusik et al. 2003): three little-endian int32 dims (theta_h,
theta_d, phi_d), then three planes (R, G, B) of float64 values, each divided by its
channel scale, indexed [theta_h][theta_d][phi_d] with theta_h = (i/n)^2 * 90 deg,
theta_d = i * 90 deg / n, phi_d = i * 180 deg / n.

The BRDF is a Beckmann lobe (alpha = 0.1) on a diffuse floor, in every channel:
    f = kd/pi + ks * D(theta_h) / (4 cos^2 theta_h),
    D = exp(-tan^2 theta_h / alpha^2) / (pi alpha^2 cos^4 theta_h),  kd = 0.05, ks = 1,
and -1 ("missing", as MERL marks unmeasured samples) for theta_d > 60 deg.
Only 90 x 2 x 2 samples: glint reads the theta_d = 0 slice. The Rust function
glint::design::target::synthetic_merl writes the same bytes (a unit test checks it).

Usage: python3 synthetic_merl.py [OUT]   (default: synthetic.binary beside this script)
"""
import math
import os
import struct
import sys

DIMS = (90, 2, 2)
SCALE = (1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0)
ALPHA = 0.1


def angle(i, n, axis):
    x = i / n
    if axis == 0:
        return x * x * (math.pi / 2)
    if axis == 1:
        return x * (math.pi / 2)
    return x * math.pi


def brdf(th, td):
    if td > math.radians(60.0):
        return -1.0
    c = math.cos(th)
    c2 = c * c
    t = math.tan(th)
    d = math.exp(-(t * t) / (ALPHA * ALPHA)) / (math.pi * ALPHA * ALPHA * c2 * c2)
    return 0.05 / math.pi + d / (4.0 * c2)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "synthetic.binary")
    vals = [brdf(angle(a, DIMS[0], 0), angle(b, DIMS[1], 1))
            for a in range(DIMS[0]) for b in range(DIMS[1]) for _ in range(DIMS[2])]
    with open(out, "wb") as f:
        f.write(struct.pack("<3i", *DIMS))
        for s in SCALE:
            f.write(struct.pack("<%dd" % len(vals), *(v / s for v in vals)))


if __name__ == "__main__":
    main()
