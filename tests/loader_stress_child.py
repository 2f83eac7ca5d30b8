"""One child of the loader stress test (tests/test_loader_stress.py): a small scene holding five
fiberlab materials (every model, fiberlab2026 included, parameters varied by the seed), loaded with
Mitsuba's own *default* loaders -- ``mi.load_dict(d)`` for an even seed, the same scene written as
XML and ``mi.load_file(path)`` for an odd one, both parallel as Mitsuba defaults -- rendered (16 x 16,
spp 2), and ``ok`` printed.

    python tests/loader_stress_child.py SEED [--prepared] [--save IMAGE.npy] [--threads N]

``--prepared``: build the models first with ``fiberlab.mitsuba.prepare`` on this thread (the
reference path). ``--save``: write the image (float32) for a comparison between the two paths.
``--threads``: Dr.Jit's pool size (default: one thread per core). The child also prints which
threads built models and how deeply builds nested (``builds: depth=D threads=...``).
A crash shows as a negative exit code; faulthandler writes every thread's Python stack to stderr.
"""
from __future__ import annotations

import faulthandler
import sys
import tempfile
from pathlib import Path

faulthandler.enable()

import fiberlab  # noqa: E402,F401  (libLLVM selection before Dr.Jit loads)

RES, SPP = 16, 2


def materials(seed: int) -> list[dict]:
    """Five fiberlab BSDFs, every model; fiberlab2026 (1-2 s to build) rough and tilted."""
    j = 0.001 * (seed % 997)              # a new material per child: its kernels are compiled cold
    return [
        {"type": "fiberlab_nonsep", "beta": 0.22 + j, "alpha": 2.0, "eumelanin": 0.6},
        {"type": "fiberlab_deon2011", "beta": 0.28 + j, "alpha": 3.0, "eumelanin": 1.1},
        {"type": "fiberlab_huang2022", "beta": 0.3 + j, "alpha": 2.0, "eumelanin": 0.8},
        {"type": "fiberlab_fiberlab2026", "beta": 0.35 + j, "alpha": 3.0, "eumelanin": 0.9},
        {"type": "fiberlab_nonsep", "beta": 0.4 + j, "alpha": 1.0, "sigma_a": {"type": "rgb", "value": [0.3, 0.5, 0.9]}},
    ]


def scene_dict(seed: int) -> dict:
    import mitsuba as mi

    d = {"type": "scene", "integrator": {"type": "path", "max_depth": 6},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 6], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": SPP}},
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}
    for i, bsdf in enumerate(materials(seed)):
        x = 0.9 * i - 1.8
        d[f"fiber{i}"] = {"type": "cylinder", "p0": [x, -1.5, 0], "p1": [x, 1.5, 0], "radius": 0.35, "bsdf": bsdf}
    return d


def scene_xml(seed: int) -> str:
    """The scene of :func:`scene_dict`, as a Mitsuba XML document."""
    def bsdf_xml(b: dict) -> str:
        rows = []
        for k, v in b.items():
            if k == "type":
                continue
            if isinstance(v, dict):
                rows.append(f'<rgb name="{k}" value="{", ".join(str(x) for x in v["value"])}"/>')
            else:
                rows.append(f'<float name="{k}" value="{v!r}"/>')
        return f'<bsdf type="{b["type"]}">' + "".join(rows) + "</bsdf>"

    shapes = "".join(
        f'<shape type="cylinder"><float name="radius" value="0.35"/>'
        f'<point name="p0" value="{0.9 * i - 1.8!r}, -1.5, 0"/><point name="p1" value="{0.9 * i - 1.8!r}, 1.5, 0"/>'
        f"{bsdf_xml(b)}</shape>" for i, b in enumerate(materials(seed)))
    return (f'<scene version="3.0.0"><integrator type="path"><integer name="max_depth" value="6"/></integrator>'
            f'<sensor type="perspective"><float name="fov" value="40"/>'
            f'<transform name="to_world"><lookat origin="0, 0, 6" target="0, 0, 0" up="0, 1, 0"/></transform>'
            f'<film type="hdrfilm"><integer name="width" value="{RES}"/><integer name="height" value="{RES}"/>'
            f'<rfilter type="box"/></film>'
            f'<sampler type="independent"><integer name="sample_count" value="{SPP}"/></sampler></sensor>'
            f'<emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>{shapes}</scene>')


def run(seed: int, prepared: bool = False, threads: int | None = None):
    import drjit as dr
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    if threads:
        dr.set_thread_count(threads)                # more pool threads: more interleaving
    import fiberlab.mitsuba as fm

    fm.register()
    _watch_builds()
    d = scene_dict(seed)
    if prepared:
        fm.prepare(d)
    if seed % 2 == 0:
        scene = mi.load_dict(d)                     # Mitsuba's default: parallel=True
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "scene.xml"
            path.write_text(scene_xml(seed), encoding="utf-8")
            scene = mi.load_file(str(path))         # Mitsuba's default: parallel=True
    import numpy as np

    img = np.asarray(mi.render(scene, spp=SPP, seed=seed), dtype=np.float32)
    assert img.shape == (RES, RES, 3) and np.isfinite(img).all(), "non-finite render"
    return img


#: what the child saw of model building: the threads that built, and the deepest nesting of one
#: build inside another on the same thread (the old constructor's hazard: a build's Dr.Jit wait ran
#: another fiberlab constructor's loader task, which built its model right there)
BUILDS = {"threads": set(), "depth": 0}


def _watch_builds() -> None:
    import threading

    from fiberlab.render import plugins

    build, local = plugins._build, threading.local()

    def watched(key, material):
        depth = getattr(local, "depth", 0) + 1
        local.depth = depth
        BUILDS["threads"].add(threading.current_thread().name)
        BUILDS["depth"] = max(BUILDS["depth"], depth)
        try:
            return build(key, material)
        finally:
            local.depth = depth - 1

    plugins._build = watched


if __name__ == "__main__":
    args = sys.argv[1:]
    prepared = "--prepared" in args
    save = args[args.index("--save") + 1] if "--save" in args else None
    threads = int(args[args.index("--threads") + 1]) if "--threads" in args else None
    seed = int(args[0])
    img = run(seed, prepared, threads)
    if save:
        import numpy as np

        np.save(save, img)
    print(f"builds: depth={BUILDS['depth']} threads={','.join(sorted(BUILDS['threads']))}")
    print("ok")
