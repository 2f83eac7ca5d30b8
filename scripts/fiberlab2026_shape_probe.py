"""Which shape ingredient matters for fiberlab2026's TT and TRT (docs/fiberlab2026.md §2.6): on the
traces cached by scripts/fiberlab2026_accuracy.py (their ref_*.npz, 4e6-path simulations), the
model's image against variants that swap in a per-azimuth-bin shape tally -- the simulator at the
two energy nodes around theta_i, NPHI x NTH bins, RAYS paths each, one channel (the first headline
mu_a), read linearly in theta_i -- for the longitudinal geometry (theta_o mean and std per folded
|phi| bin, "Mphi") and for the azimuthal profile ("n_tally": the tallied bin powers, linear in |phi|;
"n_corr": the model's own profile times the tallied / model power per bin, linear; "n_corrstep": the
same ratio per bin, constant). Relative L1 per trace at the first headline mu_a, and the medians.

    .venv/bin/python scripts/fiberlab2026_shape_probe.py CACHE NPHI NTH RAYS     # e.g. fl2026_cache 64 180 5e4

(The model's image is the checkout's fiberlab2026: run it on the version to compare against.)
"""
import sys, math, glob, time
from pathlib import Path

import numpy as np
import fiberlab as fl
from fiberlab.grid import LOBES, LatLong
from fiberlab.lobes.longitudinal import longitudinal_scattering
from fiberlab.lobes.longitudinal_moments import geometry_from_moments
from fiberlab.models.fiberlab2026 import energy_nodes
from fiberlab.suite.grid import PAPER_VALUES
from fiberlab.simulator import simulate_incidences
from fiberlab import backend as B
F64 = B.arrays("llvm").Float64
g = LatLong(400, 100)
dO = g.solid_angle[:, None]
TH, PH = g.theta, g.phi
NPHI = int(sys.argv[2]); NTH = int(sys.argv[3]); RAYS = int(float(sys.argv[4]))
NB = NPHI // 2
gs = LatLong(NPHI, NTH)
cent = (np.arange(NB) + 0.5) * math.pi / NB

def l1(a, b):
    return float((np.abs(a - b) * dO).sum() / (b * dO).sum())

def node_stats(S):
    """S (lobe, theta, phi) of the shape tally -> per lobe: folded bin power (NB), mean, std."""
    P = S * gs.solid_angle[None, :, None]
    Pf = P[:, :, NB:] + P[:, :, :NB][:, :, ::-1]          # fold phi <-> -phi: bins NB.. are phi>0
    pw = Pf.sum(axis=1)                                   # (lobe, NB)
    w = Pf / np.maximum(pw[:, None, :], 1e-300)
    m = (w * gs.theta[None, :, None]).sum(axis=1)
    var = (w * (gs.theta[None, :, None] - m[:, None, :]) ** 2).sum(axis=1) - (math.pi / NTH) ** 2 / 12
    return pw, m, np.sqrt(np.maximum(var, (0.1 * math.pi / NTH) ** 2))

def M_image(cone_phi, v_phi, k=4):
    sub = (np.arange(k) + 0.5) / k
    edges = np.linspace(-math.pi / 2, math.pi / 2, 101)
    ts = (edges[:-1, None] + sub[None, :] * (math.pi / 100)).ravel()
    T, C = np.meshgrid(ts, cone_phi, indexing="ij"); _, V = np.meshgrid(ts, v_phi, indexing="ij")
    m = np.asarray(longitudinal_scattering(F64(V.ravel()), F64(C.ravel()), F64(T.ravel())), dtype=np.float64)
    return m.reshape(100, k, -1).mean(axis=1)

def interp_phi(vals, ok):
    return np.interp(np.abs(PH), cent[ok], vals[ok])

rows = []
t_sim = 0
for f in sorted(glob.glob(str(Path(sys.argv[1]) / 'ref_*_4000000.npz'))):
    r = dict(np.load(f))
    mus = list(PAPER_VALUES['mu_a'])
    ti = float(r['theta_i'])
    mu0 = mus[int(r['head'][0])]
    fib = fl.Fiber(eta=float(r['eta']), beta=float(r['beta']), alpha=float(r['alpha']), mu_a=[mu0])
    nodes = energy_nodes(fib.alpha)
    j = int(np.clip(np.searchsorted(nodes, ti), 1, nodes.size - 1))
    fr = float(np.clip((ti - nodes[j - 1]) / (nodes[j] - nodes[j - 1]), 0, 1))
    t0 = time.perf_counter()
    ds = simulate_incidences(fib, [float(nodes[j - 1]), float(nodes[j])], rays=RAYS, seeds=[777 + j - 1, 777 + j], resolution=(NPHI, NTH))
    t_sim += time.perf_counter() - t0
    S = ds['S'].values[:, :, 0]                   # (node, lobe, theta, phi)
    st = [node_stats(S[0]), node_stats(S[1])]
    model = fl.models.get('fiberlab2026', fib)
    img = model.image(ti, resolution=(400, 100), supersample=int(r['supersample']))
    Sm = img['S'].sel(lobe=list(LOBES)).transpose('mu_a', 'lobe', 'theta_o', 'phi').values[0]
    dphi = 2 * math.pi / 400
    for li, name in ((1, 'TT'), (2, 'TRT')):
        ref = r['ref_head'][0, li]; mod = Sm[li]
        E = (ref * dO).sum()
        if E < 1e-3: continue
        nsim = (ref * dO).sum(axis=0); nmod = (mod * dO).sum(axis=0); Em = nmod.sum()
        Mmod = np.where(nmod > 0, mod / np.maximum(nmod, 1e-300), 0)
        # interpolated node stats
        pw = (1 - fr) * st[0][0][li] + fr * st[1][0][li]
        pwn = pw / max(pw.sum(), 1e-300)
        ok0 = st[0][0][li] > 0.002 * st[0][0][li].sum(); ok1 = st[1][0][li] > 0.002 * st[1][0][li].sum()
        m = np.where(ok0 & ok1, (1 - fr) * st[0][1][li] + fr * st[1][1][li], np.where(ok0, st[0][1][li], st[1][1][li]))
        s = np.where(ok0 & ok1, (1 - fr) * st[0][2][li] + fr * st[1][2][li], np.where(ok0, st[0][2][li], st[1][2][li]))
        ok = ok0 | ok1
        if ok.sum() < 2: continue
        cone, v = geometry_from_moments(interp_phi(m, ok), interp_phi(s, ok))
        Mphi = M_image(cone, v)
        # n variants: (i) tally histogram (piecewise linear through bin centres), (ii) d'Eon x ratio
        ntal = np.interp(np.abs(PH), cent, pwn / (2 * math.pi / NPHI) / 2)   # density per rad (two folded halves)
        ntal = ntal / (ntal.sum() * dphi)
        nhat = nmod / max(Em, 1e-300) / dphi                                 # model density per rad
        idx = np.minimum((np.abs(PH) / math.pi * NB).astype(int), NB - 1)
        binmass = np.array([nhat[idx == b].sum() * dphi for b in range(NB)])
        ratio = np.where(binmass > 1e-6, pwn / np.maximum(binmass, 1e-300), 0.0)
        ncor = nhat * np.interp(np.abs(PH), cent, ratio)
        ncor = ncor / max(ncor.sum() * dphi, 1e-300)
        ncor_step = nhat * ratio[idx]; ncor_step /= max(ncor_step.sum() * dphi, 1e-300)
        variants = {
            'model': mod,
            'Mphi x n_model': Mphi * nmod[None, :] / dphi,
            'M_model x n_tally': Mmod * (Em * ntal * dphi)[None, :],
            'M_model x n_corr': Mmod * (Em * ncor * dphi)[None, :],
            'Mphi x n_tally': Mphi * (Em * ntal)[None, :],
            'Mphi x n_corr': Mphi * (Em * ncor)[None, :],
            'Mphi x n_corrstep': Mphi * (Em * ncor_step)[None, :],
        }
        rows.append((name, float(r['eta']), float(r['beta']), math.degrees(float(r['alpha'])), ti, {k: l1(v_, ref) for k, v_ in variants.items()}))
keys = list(rows[0][5])
print(f"NPHI {NPHI} NTH {NTH} rays {RAYS:g}; sim seconds {t_sim:.1f}")
print("lobe eta beta alpha theta_i | " + " | ".join(keys))
for x in rows:
    print(f"{x[0]:4s} {x[1]:.3f} {x[2]:<6g} {x[3]:+.0f} {x[4]:<5g} | " + " | ".join(f"{x[5][k]:.3f}" for k in keys))
for name in ('TT', 'TRT'):
    sel = np.array([[x[5][k] for k in keys] for x in rows if x[0] == name])
    print(name, 'medians', ' | '.join(f'{v:.3f}' for v in np.median(sel, axis=0)))
