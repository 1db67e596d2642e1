#!/usr/bin/env python3
"""A straightforward vectorised numpy implementation of facet's planar fit
(docs/fit.md), for `make bench`: the same data (merged signals, weights,
per-pixel geometry dumped by bench_fit), the same model (SPEC §2) and the
same search (grid in t = 1/sigma^2 with sqrt(2) steps in sigma, then a
bracketed refinement: golden section here, 50 steps, vectorised over pixels).
Prints its throughput and its agreement with the C fit.

usage: fit_numpy.py WORKDIR/numpy.bin C_PIXELS_PER_SECOND"""
import sys, time
import numpy as np

def fresnel(c, n, k):
    # Exact unpolarised Fresnel for incidence from air onto n + ik, through
    # complex arithmetic (independent of the C code's real a^2/b^2 form).
    eta = n + 1j * k
    s2 = 1.0 - c * c
    ct = np.sqrt(eta * eta - s2) / eta          # cos of the refracted angle (complex)
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)

def c_norm(s):
    from math import erf, pi, sqrt
    return 1.0 / (s * sqrt(pi / 2) * erf(pi / (2 * sqrt(2) * s)))

def main():
    path, c_rate = sys.argv[1], float(sys.argv[2])
    raw = np.fromfile(path, dtype=np.float64)
    nl, npx = int(raw[0]), int(raw[1])
    eta_n, eta_k, smin, smax = raw[2], raw[3], raw[4], raw[5]
    lights = raw[8:8 + 4 * nl].reshape(nl, 4)
    rec = raw[8 + 4 * nl:].reshape(npx, 7 + 2 * nl + 1)
    P, v, cam = rec[:, 0:3], rec[:, 3:6], rec[:, 6]
    S, w, sigma_c = rec[:, 7:7 + nl], rec[:, 7 + nl:7 + 2 * nl], rec[:, -1]

    t0 = time.perf_counter()
    d = lights[None, :, 0:3] - P[:, None, :]
    r2 = np.sum(d * d, axis=2)
    l = d / np.sqrt(r2)[..., None]
    E = lights[None, :, 3] / r2
    h = l + v[:, None, :]
    h /= np.linalg.norm(h, axis=2)[..., None]
    nl_ = l[..., 2]; nv = v[:, 2][:, None]; nh = h[..., 2]
    vh = np.sum(v[:, None, :] * h, axis=2); lh = np.sum(l * h, axis=2)
    G = np.minimum(1.0, np.minimum(2 * nh * nv / vh, 2 * nh * nl_ / vh))
    F = fresnel(np.clip(lh, 0, 1), eta_n, eta_k)
    lit = nl_ > 0
    A = np.where(lit, cam[:, None] * E * nl_, 0.0)
    B = np.where(lit, cam[:, None] * E * F * G / (4 * nv), 0.0)
    a = 0.5 * np.arccos(np.clip(nh, -1, 1)) ** 2
    w = np.where(lit, w, 0.0)
    SS = np.sum(w * S * S, 1); SA = np.sum(w * S * A, 1); AA = np.sum(w * A * A, 1)

    def chi2(t):
        Ee = B * np.exp(-a * t[:, None])
        AE = np.sum(w * A * Ee, 1); EE = np.sum(w * Ee * Ee, 1); SE = np.sum(w * S * Ee, 1)
        det = AA * EE - AE * AE
        with np.errstate(divide="ignore", invalid="ignore"):
            kd = (SA * EE - SE * AE) / det
            q = (AA * SE - AE * SA) / det
        ok = (kd >= 0) & (q >= 0) & (det > 0)
        c_full = SS - kd * SA - q * SE
        kd1 = np.where((AA > 0) & (SA > 0), SA / np.where(AA > 0, AA, 1), 0)
        c1 = SS - kd1 * SA
        q2 = np.where((EE > 0) & (SE > 0), SE / np.where(EE > 0, EE, 1), 0)
        c2 = SS - q2 * SE
        return np.where(ok, c_full, np.minimum(c1, c2))

    tmin, tmax = 1 / smax ** 2, 1 / smin ** 2
    grid = [tmin]
    while grid[-1] * 2 < tmax * (1 - 1e-12):
        grid.append(grid[-1] * 2)
    grid.append(tmax)
    grid = np.array(grid)
    vals = np.stack([chi2(np.full(npx, t)) for t in grid], axis=1)
    k = np.argmin(vals, axis=1)
    lo = np.log(grid[np.maximum(k - 1, 0)]); hi = np.log(grid[np.minimum(k + 1, len(grid) - 1)])
    g = 0.6180339887498949
    u1 = hi - g * (hi - lo); u2 = lo + g * (hi - lo)
    f1 = chi2(np.exp(u1)); f2 = chi2(np.exp(u2))
    for _ in range(50):
        left = f1 <= f2
        hi = np.where(left, u2, hi); lo = np.where(left, lo, u1)
        nu1 = np.where(left, hi - g * (hi - lo), u2)
        nu2 = np.where(left, u1, lo + g * (hi - lo))
        nf = chi2(np.exp(np.where(left, nu1, nu2)))
        f1, f2 = np.where(left, nf, f2), np.where(left, f1, nf)
        u1, u2 = nu1, nu2
    t_best = np.exp(np.where(f1 <= f2, u1, u2))
    global DEBUG
    DEBUG = dict(chi2=chi2, sigma_c=sigma_c, grid=grid, vals=vals)
    sigma = 1 / np.sqrt(t_best)
    el = time.perf_counter() - t0
    rate = npx / el
    good = np.isfinite(sigma_c) & (sigma_c > smin * 1.001) & (sigma_c < smax * 0.999)
    rel = np.abs(sigma[good] - sigma_c[good]) / sigma_c[good]
    print("bench: numpy    %d pixels in %.3f s: %.0f pixel fits/s (1 thread, numpy %s)" % (npx, el, rate, np.__version__))
    print("bench: numpy vs C sigma on the same pixels: median |rel diff| %.2e, p99 %.2e (%d pixels)"
          % (np.median(rel), np.quantile(rel, 0.99), good.sum()))
    print("bench: C fit is %.0fx faster than numpy (C: all cores; per core %.0fx)"
          % (c_rate / rate, c_rate / rate / max(1, __import__('os').cpu_count())))

if __name__ == "__main__":
    main()
