"""fiberlab's models as a header-only C++17 library (``cpp/``, docs/cpp.md): building its C ABI
with the system compiler, ctypes bindings, the fiberlab2026 table export and the C++ benchmarks.

* :func:`cpp_root` finds ``cpp/`` in the source tree; :func:`build_library` compiles
  ``cpp/capi/fiberlab_c.cpp`` into a shared library (the system ``c++``, C++17, no other
  dependency) in a cache directory keyed by the sources and the flags; :func:`library` loads it.
* :class:`CppModel` is one C++ model (``chiang2016``, ``deon2011``, ``nonsep``, ``fiberlab2026``)
  behind the C ABI, with ``eval``, ``pdf`` and ``sample`` on NumPy arrays of directions (n, 3) in
  the fiber frame.
* :func:`export_tables` writes the table file the C++ fiberlab2026 reads (its format: docs/cpp.md).
* :func:`bench` measures, in one run, single-thread C++ evals/s and samples/s of nonsep,
  fiberlab2026 and deon2011 relative to the header's own chiang2016 at the bench material, the
  Python (Dr.Jit) models' throughput per core, and nonsep's material build time at beta 0.3 and
  0.02 (``fiberlab bench cpp`` prints them, at the bench material of ``fiberlab.tools.bench``).

ctypes (not nanobind or pybind11) because it needs no build dependency: the library is a plain C
ABI that any language can load, and the tests compile it with nothing but the system compiler.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from .errors import FiberlabError

__all__ = ["cpp_root", "compiler", "build_library", "library", "CppModel", "bench", "build_seconds", "export_tables",
           "FLAGS", "MODELS", "TABLE_MAGIC", "TABLE_FILE_VERSION"]

#: the models the C++ header builds from a material alone (fiberlab2026 also reads a table file)
MODELS = ("chiang2016", "deon2011", "nonsep")
#: warnings are errors: the header must compile cleanly with -Wall -Wextra
FLAGS = ("-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared")


def cpp_root() -> Path:
    """The ``cpp/`` directory of the source tree (next to ``src/``), or FIBERLAB_CPP_ROOT."""
    env = os.environ.get("FIBERLAB_CPP_ROOT")
    root = Path(env) if env else Path(__file__).resolve().parents[2] / "cpp"
    if not (root / "include" / "fiberlab" / "fiberlab.hpp").is_file():
        raise FiberlabError(f"the C++ sources are not at {root} (set FIBERLAB_CPP_ROOT to the cpp/ directory)")
    return root


def compiler() -> str | None:
    """The C++ compiler: $CXX, else the first of c++, g++, clang++ on PATH (None if there is none)."""
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _sources(root: Path) -> list[Path]:
    return sorted(list((root / "include").rglob("*.hpp")) + list((root / "capi").glob("*")))


def build_library(out_dir=None, extra_flags=(), cxx: str | None = None) -> Path:
    """Compile the C ABI into ``out_dir`` (default: a cache directory under ~/.cache/fiberlab/cpp,
    or FIBERLAB_CPP_CACHE) and return the library's path; an existing build of the same sources
    and flags is reused."""
    root = cpp_root()
    cxx = cxx or compiler()
    if cxx is None:
        raise FiberlabError("no C++ compiler found (set CXX or install g++)")
    flags = list(FLAGS) + list(extra_flags)
    digest = hashlib.sha256()
    for p in _sources(root):
        digest.update(p.name.encode() + p.read_bytes())
    digest.update(" ".join([cxx] + flags).encode())
    key = digest.hexdigest()[:16]
    if out_dir is None:
        out_dir = Path(os.environ.get("FIBERLAB_CPP_CACHE", Path.home() / ".cache" / "fiberlab" / "cpp"))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"libfiberlab_c-{key}.so"
    if lib.is_file():
        return lib
    tmp = out_dir / f".{lib.name}.{os.getpid()}"
    cmd = [cxx, *flags, "-I", str(root / "include"), str(root / "capi" / "fiberlab_c.cpp"), "-o", str(tmp)]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise FiberlabError(f"compiling the C ABI failed ({' '.join(cmd)}):\n{run.stderr[-4000:]}")
    os.replace(tmp, lib)
    return lib


_LIBS: dict = {}


def library(path=None) -> ctypes.CDLL:
    """The C ABI loaded by ctypes (built by :func:`build_library` unless ``path`` is given)."""
    path = str(path or build_library())
    if path in _LIBS:
        return _LIBS[path]
    lib = ctypes.CDLL(path)
    d, i, l, u = ctypes.c_double, ctypes.c_int, ctypes.c_long, ctypes.c_uint
    dp, cp, vp = ctypes.POINTER(ctypes.c_double), ctypes.c_char_p, ctypes.c_void_p
    lib.fl_create.argtypes = [cp, d, d, d, dp, cp, i, ctypes.POINTER(vp), cp, i]
    lib.fl_destroy.argtypes = [vp]
    lib.fl_destroy.restype = None
    lib.fl_sample_dimensions.argtypes = [vp]
    lib.fl_info.argtypes = [vp, cp, dp]
    lib.fl_eval.argtypes = [vp, l, dp, dp, dp]
    lib.fl_pdf.argtypes = [vp, l, dp, dp, dp]
    lib.fl_sample.argtypes = [vp, l, dp, dp, dp, dp, dp]
    lib.fl_time.argtypes = [vp, i, l, u, dp, dp]
    lib.fl_time_build.argtypes = [cp, d, d, d, dp, cp, i, i, dp, cp, i]
    _LIBS[path] = lib
    return lib


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def _rows(w, n=None) -> np.ndarray:
    """Directions as a C-contiguous float64 (n, 3) array; one row is repeated to n."""
    a = np.ascontiguousarray(np.asarray(w, dtype=np.float64))
    if a.ndim == 1:
        a = a.reshape(1, 3)
    if a.shape[-1] != 3:
        raise FiberlabError(f"directions must have shape (n, 3), got {a.shape}")
    if n is not None and a.shape[0] == 1 and n != 1:
        a = np.ascontiguousarray(np.repeat(a, n, axis=0))
    return a


def _options(opts: dict) -> bytes:
    """key=value,... (numbers; a path for fiberlab2026's ``table``, which may hold no comma)."""
    items = []
    for k, v in opts.items():
        if v is None:
            continue
        if k == "table":
            v = str(os.fspath(v))
            if "," in v:
                raise FiberlabError(f"the table file's path may not contain a comma: {v!r}")
            items.append(f"table={v}")
        else:
            try:
                items.append(f"{k}={float(v)!r}")
            except (TypeError, ValueError):
                raise FiberlabError(f"option {k} must be a number, got {v!r}") from None
    return ",".join(items).encode()


def _mu3(mu_a) -> np.ndarray:
    mu = np.atleast_1d(np.asarray(mu_a, dtype=np.float64)).ravel()
    if mu.size == 1:
        mu = np.repeat(mu, 3)
    if mu.size != 3:
        raise FiberlabError(f"the C++ models take one or three mu_a values, got {mu.size}")
    return np.ascontiguousarray(mu)


class CppModel:
    """One C++ model behind the C ABI. ``fiber``: a :class:`fiberlab.Fiber` (or eta, beta, alpha,
    mu_a given by keyword); ``single``: compute in float instead of double; ``options``: the
    model's options (chiang2016: beta_m, beta_n, n_nodes; deon2011 / nonsep: n_nodes, max_order)."""

    def __init__(self, name: str, fiber=None, *, eta=None, beta=None, alpha=None, mu_a=None, single=False,
                 lib=None, **options):
        if fiber is not None:
            eta, beta, alpha, mu_a = fiber.eta, fiber.beta, fiber.alpha, fiber.mu_a
        self.name, self.single = name, bool(single)
        self.lib = lib if isinstance(lib, ctypes.CDLL) else library(lib)
        self._mu = _mu3(mu_a)
        handle = ctypes.c_void_p()
        err = ctypes.create_string_buffer(512)
        rc = self.lib.fl_create(name.encode(), float(eta), float(beta), float(alpha), _ptr(self._mu),
                                _options(options), int(self.single), ctypes.byref(handle), err, len(err))
        if rc != 0:
            raise FiberlabError(f"{name}: {err.value.decode() or f'status {rc}'}")
        self._h = handle
        self.sample_dimensions = self.lib.fl_sample_dimensions(self._h)

    def __del__(self):
        h = getattr(self, "_h", None)
        if h:
            self.lib.fl_destroy(h)
            self._h = None

    def info(self, key: str) -> float:
        v = ctypes.c_double()
        if self.lib.fl_info(self._h, key.encode(), ctypes.byref(v)) != 0:
            raise FiberlabError(f"{self.name} has no info {key!r}")
        return v.value

    def _check(self, rc, what):
        if rc != 0:
            raise FiberlabError(f"{self.name}.{what} failed (status {rc})")

    def eval(self, wi, wo) -> np.ndarray:
        """S(wi, wo), shape (n, 3)."""
        wo = _rows(wo)
        wi = _rows(wi, wo.shape[0])
        out = np.empty((wo.shape[0], 3))
        self._check(self.lib.fl_eval(self._h, wo.shape[0], _ptr(wi), _ptr(wo), _ptr(out)), "eval")
        return out

    def pdf(self, wi, wo) -> np.ndarray:
        wo = _rows(wo)
        wi = _rows(wi, wo.shape[0])
        out = np.empty(wo.shape[0])
        self._check(self.lib.fl_pdf(self._h, wo.shape[0], _ptr(wi), _ptr(wo), _ptr(out)), "pdf")
        return out

    def sample(self, wi, u):
        """(wo (n, 3), weight (n, 3), pdf (n,)) for uniforms u of shape (n, sample_dimensions)."""
        u = np.ascontiguousarray(np.asarray(u, dtype=np.float64))
        if u.ndim != 2 or u.shape[1] != self.sample_dimensions:
            raise FiberlabError(f"u must have shape (n, {self.sample_dimensions}), got {u.shape}")
        n = u.shape[0]
        wi = _rows(wi, n)
        wo, weight, pdf = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        self._check(self.lib.fl_sample(self._h, n, _ptr(wi), _ptr(u), _ptr(wo), _ptr(weight), _ptr(pdf)), "sample")
        return wo, weight, pdf

    def time(self, what: str, n: int, seed: int = 1) -> float:
        """Seconds for n evals ("eval") or samples ("sample") timed inside the library."""
        s, c = ctypes.c_double(), ctypes.c_double()
        self._check(self.lib.fl_time(self._h, 0 if what == "eval" else 1, int(n), int(seed), ctypes.byref(s),
                                     ctypes.byref(c)), "time")
        return s.value


def build_seconds(name: str, fiber, repeats: int = 3, lib=None, single=False, **options) -> float:
    """Median seconds to build the C++ model ``name`` for ``fiber`` (tables included)."""
    lib = lib if isinstance(lib, ctypes.CDLL) else library(lib)
    s = ctypes.c_double()
    err = ctypes.create_string_buffer(512)
    rc = lib.fl_time_build(name.encode(), fiber.eta, fiber.beta, fiber.alpha, _ptr(_mu3(fiber.mu_a)),
                           _options(options), int(single), int(repeats), ctypes.byref(s), err, len(err))
    if rc != 0:
        raise FiberlabError(f"{name}: {err.value.decode()}")
    return s.value


def _print(out, line: str) -> None:
    if out is None:
        print(line)
        return
    try:
        out.print(line, soft_wrap=True)
    except TypeError:
        out.print(line)


def bench(material: dict, out=None, pairs: int = 1 << 16, repeats: int = 5, python: bool = True, lib=None,
          table=None) -> dict:
    """The C++ header's benchmarks, every line ending in a ratio measured in this run:

    * single-thread C++ evals/s and samples/s of nonsep, fiberlab2026 and deon2011 (double and
      float) relative to the header's own chiang2016 at the bench material (goal >= 0.25), timed
      inside the library (``fl_time``: no ctypes call per evaluation);
    * each against the Python (Dr.Jit, float32, LLVM) model's evals/s and samples/s per core;
    * the nonsep material build time in C++ at beta 0.3 (goal <= 50 ms) and 0.02 (goal <= 0.5 s).

    ``material``: eta, beta, alpha_deg, sigma_a (``fiberlab bench``'s). ``table``: a fiberlab2026
    table file of the bench material (default: exported here from the
    material's table, measured once per material as ``fl.models.get`` does)."""
    import tempfile

    from .fiber import Fiber, deg

    m = material
    fib = Fiber(eta=m["eta"], beta=m["beta"], alpha=deg(m["alpha_deg"]), mu_a=m["sigma_a"])
    lib = lib if isinstance(lib, ctypes.CDLL) else library(lib)
    tmp = tempfile.TemporaryDirectory()
    if table is None:
        table = export_tables(fib, Path(tmp.name) / "fiberlab2026.bin")
    names = MODELS + ("fiberlab2026",)
    results: dict = {}
    for single in (False, True):
        prec = "float" if single else "double"
        models = {name: CppModel(name, fib, single=single, lib=lib, **({"table": table} if name == "fiberlab2026" else {}))
                  for name in names}
        rates = {}
        for what in ("eval", "sample"):
            for name, model in models.items():
                k = pairs // 8 if name == "chiang2016" else pairs
                model.time(what, min(k, 4096))                      # warm caches
                best = min(model.time(what, k, seed=r + 1) for r in range(repeats))
                rates[(name, what)] = k / best
            base = rates[("chiang2016", what)]
            for name in names:
                r = rates[(name, what)]
                results[f"{prec} {name} {what}s_per_s"] = r
                line = f"cpp {prec:6s} {what:6s} {name:12s} {r / 1e6:8.3f} M/s (1 thread)"
                if name != "chiang2016":
                    results[f"{prec} {name} {what} ratio"] = r / base
                    line += f"   chiang2016 (same header): {base / 1e6:.3f} M/s   ratio {r / base:.3f} (goal >= 0.25)"
                _print(out, line)
    if python:
        results.update(_python_per_core(fib, results, out, repeats, names))
    for beta, goal in ((0.3, 0.05), (0.02, 0.5)):
        t = build_seconds("nonsep", fib.with_(beta=beta), repeats=3 if beta > 0.1 else 1, lib=lib)
        results[f"nonsep build seconds beta {beta}"] = t
        _print(out, f"cpp nonsep material build at beta {beta}: {t * 1e3:.1f} ms   goal {goal * 1e3:.0f} ms   "
                    f"ratio {t / goal:.2f} (goal <= 1)")
    tmp.cleanup()
    return results


def _python_per_core(fib, results, out, repeats, names=MODELS) -> dict:
    """The Python models' evals/s and samples/s per core (float32, LLVM), and the C++ ratios to them."""
    from . import backend as _backend  # noqa: F401  (libLLVM before drjit)
    import drjit as dr

    from . import models as _models

    cores = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    rng = np.random.default_rng(7)
    n = 1 << 18
    w = rng.normal(size=(2, 3, n))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    res = {}
    for name in names:
        model = _models.get(name, fib)
        k = n if name != "chiang2016" else n // 4
        F = model.Float
        wi = tuple(F(w[0, c, :k].astype(np.float32)) for c in range(3))
        wo = tuple(F(w[1, c, :k].astype(np.float32)) for c in range(3))
        u = [F(rng.random(k).astype(np.float32) * 0.9999999) for _ in range(model.sample_dimensions)]

        def run_eval():
            dr.eval(model.eval(wi, wo))
            dr.sync_thread()

        def run_sample():
            dr.eval(model.sample(wi, u))
            dr.sync_thread()

        for what, fn in (("eval", run_eval), ("sample", run_sample)):
            fn()
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
            per_core = k / best / cores
            res[f"python {name} {what}s_per_s_per_core"] = per_core
            for prec in ("double", "float"):
                c = results[f"{prec} {name} {what}s_per_s"]
                res[f"{prec} {name} {what} ratio to python per core"] = c / per_core
            _print(out, f"python {what:6s} {name:12s} {per_core / 1e6:8.3f} M/s per core ({cores} cores)   "
                        f"cpp double {results[f'double {name} {what}s_per_s'] / 1e6:.3f} M/s   "
                        f"ratio {results[f'double {name} {what}s_per_s'] / per_core:.2f}   cpp float ratio "
                        f"{results[f'float {name} {what}s_per_s'] / per_core:.2f}")
    return res



# --- fiberlab2026's table file ---------------------------------------------------------------------

#: the file's first bytes and layout version (docs/cpp.md "fiberlab2026 table file")
TABLE_MAGIC = b"FLB2026\0"
TABLE_FILE_VERSION = 1


def export_tables(model_or_fiber, path, **options) -> Path:
    """Write what the C++ fiberlab2026 reads for one material to ``path`` and return it: the
    model's dense tables (lobe weights E_p / int n_p dphi, the profiles' theta_d, the shape tally's
    cones, widths and azimuthal profiles, on the model's theta_i nodes), evaluated by the Python
    model in float64. ``model_or_fiber``: a fiberlab2026 model, or a :class:`fiberlab.Fiber`
    (its table then measured or read from the store as ``fl.models.get("fiberlab2026", fiber,
    **options)`` does). Layout: TABLE_MAGIC, u32 version, u32 array count, then per array u32 name
    length, name, u32 ndim, u64 shape, float64 values (little-endian, C order)."""
    from . import models as _models
    from .fiber import Fiber
    from .microfacets import DISTRIBUTIONS
    from .models.fiberlab2026 import DENSE_NODES, R_NODES, SAMPLED_ORDERS, SHAPE_BINS

    if isinstance(model_or_fiber, Fiber):
        model = _models.get("fiberlab2026", model_or_fiber, dtype="float64", **options)
    else:
        model = model_or_fiber
        if getattr(model, "name", None) != "fiberlab2026":
            raise FiberlabError(f"export_tables takes a fiberlab2026 model or a Fiber, got {type(model).__name__}")
        if model.dtype != "float64":           # the same table, evaluated in float64
            model = _models.get("fiberlab2026", model.fiber, dtype="float64", table=model.energies_table,
                                n_nodes=model.n_nodes)
    fib = model.fiber
    n_mu = len(fib.mu_a)
    if n_mu not in (1, 3):
        raise FiberlabError(f"the C++ models take one or three mu_a channels, this fiber has {n_mu}")
    dense = model.dense
    weights = np.asarray(dense.lobe_weights, dtype=np.float64)                  # (lobe, channel, node)
    if n_mu == 1:
        weights = np.repeat(weights, 3, axis=1)
    theta_d = dense.profile_theta_d(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES))
    sh = dense.dense_shapes
    rows = {"cone1": sh[1][0], "sd1": np.sqrt(sh[1][1]), "cone2": sh[2][0], "sd2": np.sqrt(sh[2][1]),
            "n1": sh["n1"], "ratio2": sh["ratio2"], "n2": sh["n2"]}
    shapes = np.stack([np.asarray(rows[r], dtype=np.float64) for r in model.SHAPE_ROWS])
    mu = _mu3(fib.mu_a)
    material = np.array([fib.eta, fib.beta, fib.alpha, *mu, DISTRIBUTIONS.index(fib.microfacets), model.n_nodes,
                         float(dense.tallied_trt), R_NODES, DENSE_NODES, SHAPE_BINS, SAMPLED_ORDERS], dtype=np.float64)
    arrays = {"material": material, "lobe_weights": weights, "theta_d": theta_d, "shapes": shapes}
    path = Path(path)
    with open(path, "wb") as f:
        f.write(TABLE_MAGIC)
        f.write(np.array([TABLE_FILE_VERSION, len(arrays)], dtype="<u4").tobytes())
        for name, a in arrays.items():
            a = np.ascontiguousarray(a, dtype="<f8")
            f.write(np.array([len(name)], dtype="<u4").tobytes() + name.encode())
            f.write(np.array([a.ndim], dtype="<u4").tobytes() + np.array(a.shape, dtype="<u8").tobytes())
            f.write(a.tobytes())
    return path
