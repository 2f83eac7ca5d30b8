"""Does the plugin's pdf bias a multiple-importance-sampled render?

    .venv/bin/python scripts/mis_check.py MODEL BETA ALPHA_DEG SPP [LIGHT]

Mitsuba's ``direct`` integrator on the straight hair patch (48 x 48, 400 strands, eumelanin 0.3),
mean pixel value over 8 seeds. The reference is emitter sampling alone at 16x the samples: its
estimate f L / p_light never uses the BSDF's pdf. MIS (emitter + BSDF samples, balance weights
from the returned pdf) is unbiased only if that pdf is the density of the samples; BSDF sampling
alone uses the weight S / pdf. Prints each mean's difference from the reference in per cent and
in standard errors (docs/sampling.md)."""
import sys, time
import numpy as np
import fiberlab
from fiberlab.render import scenes as S
import mitsuba as mi

model = sys.argv[1] if len(sys.argv) > 1 else "nonsep"
beta = float(sys.argv[2]) if len(sys.argv) > 2 else 0.1
alpha = float(sys.argv[3]) if len(sys.argv) > 3 else 2.0
spp = int(sys.argv[4]) if len(sys.argv) > 4 else 64
reps = 8
LIGHT = sys.argv[5] if len(sys.argv) > 5 else "env"
mat = S.HairMaterial(beta=beta, alpha_deg=alpha, eumelanin=0.3, pheomelanin=0.0)
base = S.scene_dict("straight", model, LIGHT, material=mat, strands=400, res=(48, 48))
if model != "chiang2016":
    import fiberlab.mitsuba as fm

    fm.prepare(base)

def render(integrator, spp, seed):
    d = dict(base); d["integrator"] = integrator
    sc = mi.load_dict(d, parallel=False)
    return np.asarray(mi.render(sc, spp=spp, seed=seed), dtype=np.float64)[..., :3]

def stats(integrator, spp):
    means = []
    for r in range(reps):
        img = render(integrator, spp, 1000 + r)
        means.append(img.mean())
    m = np.array(means)
    return m.mean(), m.std(ddof=1) / np.sqrt(len(m))

t0 = time.time()
mis = stats({"type": "direct", "emitter_samples": 1, "bsdf_samples": 1}, spp)
bsdf = stats({"type": "direct", "emitter_samples": 0, "bsdf_samples": 1}, spp)
ref = stats({"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}, 16 * spp)
def rel(x):
    d = x[0] - ref[0]; se = np.hypot(x[1], ref[1])
    return f"{d/ref[0]*100:+.2f} % ({d/se:+.1f} sigma)"
print(f"{model} beta={beta} alpha={alpha} {LIGHT}: reference (emitter sampling only, {16*spp} spp) {ref[0]:.6f}+-{ref[1]:.6f}; "
      f"MIS {spp} spp {mis[0]:.6f}+-{mis[1]:.6f} {rel(mis)}; BSDF sampling only {spp} spp {bsdf[0]:.6f}+-{bsdf[1]:.6f} {rel(bsdf)}  [{time.time()-t0:.0f}s]", flush=True)
