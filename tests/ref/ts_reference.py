#!/usr/bin/env python3
"""Independent reference implementation of facet's reflectance model
(SPEC section 2), written from the SPEC text with numpy, for
tests/t_eval_reference.sh.

  ts_reference.py eval [--sigma-deg S] [--kd X] [--ks Y] [--eta-n N] [--eta-k K] < geometry
      same input and output as `facet eval`: lines
      "lx ly lz vx vy vz nx ny nz E cam" -> "I Id Is F G alpha c"
  ts_reference.py gen --seed N --count M
      random geometries (unnormalised vectors, some lights and cameras
      below the horizon) on stdout
  ts_reference.py compare FILE_A FILE_B [--rel 1e-8] [--abs 1e-300]
      compares every column; prints the worst relative difference;
      exit 1 on any mismatch

Deliberately different routes from the C code: Fresnel from the complex
refraction angle (Snell's law with complex eta, numpy complex), c(sigma)
with math.erf, vectors normalised with numpy.linalg.norm, alpha with
arccos as the SPEC writes it.
"""
import argparse
import math
import sys

import numpy as np


def fresnel_unpolarised(cos_i, eta):
    """(|r_s|^2 + |r_p|^2)/2, incidence from air onto complex eta."""
    cos_i = np.clip(cos_i, 0.0, 1.0).astype(complex)
    sin2_i = 1.0 - cos_i * cos_i
    cos_t = np.sqrt(1.0 - sin2_i / (eta * eta))    # principal branch
    r_s = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    r_p = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (np.abs(r_s) ** 2 + np.abs(r_p) ** 2)


def c_norm(sigma):
    return 1.0 / (sigma * math.sqrt(math.pi / 2.0) *
                  math.erf(math.pi / (2.0 * math.sqrt(2.0) * sigma)))


def model(geom, sigma, kd, ks, eta):
    l = geom[:, 0:3] / np.linalg.norm(geom[:, 0:3], axis=1, keepdims=True)
    v = geom[:, 3:6] / np.linalg.norm(geom[:, 3:6], axis=1, keepdims=True)
    n = geom[:, 6:9] / np.linalg.norm(geom[:, 6:9], axis=1, keepdims=True)
    E = geom[:, 9]
    cam = geom[:, 10]
    h = l + v
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    nl = np.sum(n * l, axis=1)
    nv = np.sum(n * v, axis=1)
    nh = np.sum(n * h, axis=1)
    vh = np.sum(v * h, axis=1)
    lh = np.sum(l * h, axis=1)           # = v.h: theta'_i = acos(l.h)
    alpha = np.arccos(np.clip(nh, -1.0, 1.0))
    F = fresnel_unpolarised(lh, eta)
    G = np.minimum(1.0, np.minimum(2.0 * nh * nv / vh, 2.0 * nh * nl / vh))
    c = c_norm(sigma)
    visible = (nl > 0.0) & (nv > 0.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        Id = np.where(visible, cam * E * kd * nl, 0.0)
        Is = np.where(visible, cam * E * ks * c * F * G / (4.0 * nv) *
                      np.exp(-alpha ** 2 / (2.0 * sigma ** 2)), 0.0)
    I = Id + Is
    return np.column_stack([I, Id, Is, F, G, alpha, np.full_like(I, c)])


def read_geometry(stream):
    rows = []
    for line in stream:
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        rows.append([float(x) for x in s.split()])
    return np.array(rows, dtype=float).reshape(-1, 11)


def cmd_eval(args):
    geom = read_geometry(sys.stdin)
    out = model(geom, args.sigma_deg * math.pi / 180.0, args.kd, args.ks,
                complex(args.eta_n, args.eta_k))
    for row in out:
        print(" ".join("%.17g" % x for x in row))
    return 0


def random_vectors(rng, count, min_z):
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = np.maximum(np.abs(d[:, 2]), min_z)
    return d * rng.uniform(0.2, 50.0, size=(count, 1))   # not unit on purpose


def cmd_gen(args):
    rng = np.random.default_rng(args.seed)
    m = args.count
    n = rng.normal(scale=0.3, size=(m, 3))
    n[:, 2] = 1.0
    n *= rng.uniform(0.1, 10.0, size=(m, 1))
    l = random_vectors(rng, m, 0.0)
    v = random_vectors(rng, m, 0.05)
    # a few lights and cameras below the horizon, and near-mirror geometries
    flip = rng.random(m) < 0.05
    l[flip, 2] *= -1.0
    flip = rng.random(m) < 0.02
    v[flip, 2] *= -1.0
    mirror = rng.random(m) < 0.2
    nn = n / np.linalg.norm(n, axis=1, keepdims=True)
    vn = v / np.linalg.norm(v, axis=1, keepdims=True)
    refl = 2.0 * np.sum(nn * vn, axis=1, keepdims=True) * nn - vn
    refl += rng.normal(scale=0.05, size=(m, 3))
    l[mirror] = refl[mirror] * 3.0
    E = rng.uniform(0.01, 100.0, size=m)
    cam = rng.uniform(0.001, 0.05, size=m)
    for i in range(m):
        vals = list(l[i]) + list(v[i]) + list(n[i]) + [E[i], cam[i]]
        print(" ".join("%.17g" % x for x in vals))
    return 0


def cmd_compare(args):
    a = np.loadtxt(args.a, ndmin=2)
    b = np.loadtxt(args.b, ndmin=2)
    if a.shape != b.shape:
        print("shape mismatch: %s vs %s" % (a.shape, b.shape))
        return 1
    diff = np.abs(a - b)
    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(diff <= args.abs, 0.0, diff / scale)
    bad = ~(rel <= args.rel)
    worst = float(np.max(rel)) if rel.size else 0.0
    r, col = np.unravel_index(int(np.argmax(rel)), rel.shape) if rel.size else (0, 0)
    names = "I Id Is F G alpha c".split()
    print("rows %d, worst relative difference %.3g (row %d, column %s), mismatches %d"
          % (a.shape[0], worst, r + 1, names[col] if col < len(names) else col,
             int(np.sum(bad))))
    return 1 if np.any(bad) else 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval")
    e.add_argument("--sigma-deg", type=float, default=5.0)
    e.add_argument("--kd", type=float, default=1.0)
    e.add_argument("--ks", type=float, default=1.0)
    e.add_argument("--eta-n", type=float, default=1.5)
    e.add_argument("--eta-k", type=float, default=0.0)
    g = sub.add_parser("gen")
    g.add_argument("--seed", type=int, default=1)
    g.add_argument("--count", type=int, default=1000)
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--rel", type=float, default=1e-8)
    c.add_argument("--abs", type=float, default=1e-300)
    args = ap.parse_args()
    return {"eval": cmd_eval, "gen": cmd_gen, "compare": cmd_compare}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
