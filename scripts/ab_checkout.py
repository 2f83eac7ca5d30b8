"""What the A/B scripts (simulate_ab.py, tally_ab.py, eval_sample_ab.py) share: their command line
(the other checkout, a repeat count, the Dr.Jit threads) and that checkout's fiberlab imported
beside this one as the package ``fiberlab_base``."""
from __future__ import annotations

import argparse
import contextlib
import importlib
import shutil
import sys
import tempfile
from pathlib import Path


def arguments(doc: str, count: str, default: int, threads: bool = True) -> argparse.Namespace:
    """Parse ``base`` (a checkout with src/fiberlab), the repeat count ``count`` and, with
    ``threads``, ``--threads``; exit with a one-line error when base has no src/fiberlab."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("base", type=Path, help="the other checkout (its src/fiberlab is imported under another name)")
    ap.add_argument(count, type=int, nargs="?", default=default)
    if threads:
        ap.add_argument("--threads", type=int, default=0, help="Dr.Jit threads (0: the default)")
    args = ap.parse_args()
    if not (args.base / "src" / "fiberlab" / "__init__.py").is_file():
        sys.exit(f"error: no src/fiberlab in {args.base}")
    return args


@contextlib.contextmanager
def base_package(base: Path):
    """The checkout's fiberlab as the module ``fiberlab_base`` for the duration of the block: the
    package's imports are relative, so a copy under another name is a second, separate package."""
    tmp = Path(tempfile.mkdtemp(prefix="fiberlab_ab_"))
    try:
        shutil.copytree(base / "src" / "fiberlab", tmp / "fiberlab_base", ignore=shutil.ignore_patterns("__pycache__"))
        sys.path.insert(0, str(tmp))
        yield importlib.import_module("fiberlab_base")
    finally:
        sys.path.remove(str(tmp))
        shutil.rmtree(tmp, ignore_errors=True)
