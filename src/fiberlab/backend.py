"""Choosing and checking the Dr.Jit backend, the settings native libraries read at import, and
handing per-channel arrays from Dr.Jit to NumPy (:func:`channels_last`).

Dr.Jit's LLVM backend loads a shared libLLVM at run time. Debian 12 preinstalls libLLVM 15/16,
which abort the whole process (``Cannot select ... fminimum``) on kernels that use min/max; libLLVM
19 works. :func:`configure` points ``DRJIT_LIBLLVM_PATH`` at a good library *before* Dr.Jit is
imported (``import fiberlab`` does this first), unless the user already chose one.

All numerical code in fiberlab is written once over Dr.Jit arrays; :func:`arrays` hands out the
array namespace (``drjit.llvm`` or ``drjit.cuda``) that callers instantiate it with.
"""
from __future__ import annotations

import glob
import os
import subprocess
import sys

_CANDIDATE_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib")
_GOOD_VERSIONS = (21, 20, 19, 18, 17)


def find_libllvm() -> str | None:
    """Path of the newest libLLVM >= 17 on this machine, or None."""
    for version in _GOOD_VERSIONS:
        for d in _CANDIDATE_DIRS:
            for pattern in (f"libLLVM.so.{version}*", f"libLLVM-{version}.so"):
                hits = sorted(glob.glob(os.path.join(d, pattern)))
                if hits:
                    return hits[0]
    return None


def configure() -> None:
    """Select a usable libLLVM for Dr.Jit unless the environment already names one."""
    if "drjit" in sys.modules or os.environ.get("DRJIT_LIBLLVM_PATH"):
        return
    path = find_libllvm()
    if path:
        os.environ["DRJIT_LIBLLVM_PATH"] = path


def configure_numpy() -> None:
    """Turn off NumPy's transparent-huge-page advice unless the environment already sets it.

    NumPy asks the kernel for huge pages (``madvise(MADV_HUGEPAGE)``) on every array of 4 MB and
    more. Where the kernel's THP defrag policy is ``madvise`` (``/sys/kernel/mm/transparent_hugepage/
    defrag``), a page fault in such an array may stall in direct memory compaction, and the stalls
    grow as a long-running process fragments memory: the suite's metrics pass repeated on one trace
    spent 0.3, 3.9, then 5.4 s of system time per call (docs/benchmarks.md). ``NUMPY_MADVISE_HUGEPAGE``
    is NumPy's documented switch, read when NumPy is imported; processes started from this one (the
    suite's workers) inherit it."""
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")


#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


def retain_freed_memory() -> bool:
    """Let the C library's malloc keep freed memory for reuse instead of handing it back to the
    kernel; True where that took effect (glibc's ``mallopt``), False elsewhere.

    glibc serves every block of more than 32 MB (and, below that, of more than its adaptive
    threshold) from a fresh ``mmap`` region and unmaps it on free, so each of the metrics pass's
    large NumPy temporaries (tens of MB per image) faults in all its pages again and the kernel
    zeroes them: about 1 s of system time in a 2.5 s image at beta 0.0025 (docs/benchmarks.md).
    With mmap off and the heap never trimmed, the same pages are reused; the cost is that the
    process keeps its peak memory. Meant for long-lived workers (the suite's, ``bench grid``), not
    for a library imported into someone else's program."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))


configure()
configure_numpy()


#: points per block of :func:`interleave` (a block's channels stay in cache)
_INTERLEAVE_BLOCK = 8192


def interleave(arrays, out=None):
    """Equal-length NumPy arrays (or ones that broadcast to the longest) as the columns of one
    array (n, channels), written into ``out`` if given. Block by block: stacking whole arrays
    writes each channel with the stride of a point, 0.2 s for 14 channels of 1.4 M float32 points
    against 0.06 s in blocks of _INTERLEAVE_BLOCK."""
    import numpy as np

    arrays = [np.asarray(a).ravel() for a in arrays]
    n = max(a.size for a in arrays)
    arrays = [np.broadcast_to(a, (n,)) for a in arrays]
    if out is None:
        out = np.empty((n, len(arrays)), dtype=np.result_type(*arrays))
    for s in range(0, n, _INTERLEAVE_BLOCK):
        e = s + _INTERLEAVE_BLOCK
        np.stack([a[s:e] for a in arrays], axis=1, out=out[s:e])
    return out


def channels_last(values, dtype=None):
    """Per-channel Dr.Jit arrays of one width as one NumPy array (width, channels), in ``dtype``
    (default: the arrays' own precision), by :func:`interleave`."""
    import drjit as dr
    import numpy as np

    dr.eval(values)
    return interleave([np.asarray(v, dtype=dtype) for v in values])


def cuda_available() -> bool:
    import drjit as dr

    return bool(dr.has_backend(dr.JitBackend.CUDA))


def plain(backend: str) -> str:
    """The backend without automatic differentiation ('llvm_ad' -> 'llvm'): tables and other
    precomputed data are built there and only converted to the caller's array type."""
    return backend[:-3] if backend.endswith("_ad") else backend


def require(backend: str) -> str:
    """``backend`` once it names a backend this machine has (FiberlabError otherwise); cheap, so the
    command line calls it before any work."""
    arrays(backend)
    return backend


def arrays(backend: str = "llvm"):
    """The Dr.Jit array namespace for ``backend``: 'llvm', 'cuda', 'auto' (CUDA when present), or
    'llvm_ad' / 'cuda_ad' (the differentiable arrays, e.g. of Mitsuba's ``*_ad_*`` variants)."""
    import drjit as dr

    from .errors import FiberlabError

    if not isinstance(backend, str):
        raise FiberlabError(f"backend must be a name such as 'llvm', got {backend!r}")
    if backend in ("llvm_ad", "cuda_ad"):
        return getattr(arrays(plain(backend)), "ad")
    if backend == "auto":
        backend = "cuda" if cuda_available() else "llvm"
    if backend == "cuda":
        if not cuda_available():
            raise FiberlabError("backend 'cuda': no CUDA device is available on this machine (use 'llvm' or 'auto')")
        return dr.cuda
    if backend == "llvm":
        if not dr.has_backend(dr.JitBackend.LLVM):
            raise FiberlabError(
                "backend 'llvm': Dr.Jit's LLVM backend is unavailable. Install libLLVM >= 17 "
                "(Debian: apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH."
            )
        return dr.llvm
    raise FiberlabError(f"unknown backend {backend!r} (expected 'llvm', 'cuda' or 'auto')")


_PROBE = """
import drjit as dr
from drjit.llvm import Float
x = dr.arange(Float, 64) / 7.0
y = dr.minimum(dr.maximum(x, 1.5), 4.0)
dr.eval(y)
print(y[3], y[63])
"""


def check() -> int:
    """Run a min/max kernel in a child process (an unusable libLLVM aborts the process)."""
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True)
    lib = env.get("DRJIT_LIBLLVM_PATH", "(Dr.Jit default)")
    if r.returncode != 0:
        print(f"fiberlab: Dr.Jit LLVM backend FAILED with libLLVM {lib}:\n{r.stderr.strip()[-800:]}", file=sys.stderr)
        print("fiberlab: install libllvm19 (apt-get install libllvm19) and set DRJIT_LIBLLVM_PATH", file=sys.stderr)
        return 1
    print(f"fiberlab: Dr.Jit LLVM backend OK (libLLVM: {lib})")
    return 0


if __name__ == "__main__":
    if "--check" in sys.argv:
        sys.exit(check())
    print(os.environ.get("DRJIT_LIBLLVM_PATH", ""))
