"""fiberlab — light scattering from fibers: simulator, models, sampling, validation, rendering.

    import fiberlab as fl
    fib = fl.Fiber(eta=1.55, beta=0.04, alpha=fl.deg(-2), mu_a=0.25)
    sim = fl.simulate(fib, theta_i=0.5, rays=10_000_000, seed=0)

Layout (each layer imports only the layers before it; tests/test_architecture.py checks it):

* parameters and maths: ``errors``, ``version``, ``backend``, ``fiber``, ``frame``, ``optics``,
  ``grid``, ``special`` (and the leaves ``io``, ``progress``);
* ``simulator`` -- the ground truth (parameters and maths only);
* ``lobes`` -- every lobe formula once: longitudinal M, azimuthal A/Phi/N, Nusselt maps, the
  trimmed logistic, h-quadrature batching, tables;
* ``sampling`` -- the fixed-point sampler the d'Eon models call;
* ``models`` -- one module per model (eval, sample, pdf side by side) behind ``models.base.FiberModel``,
  composed of lobe parts; the registry; the tables a model reads (``models.table_store``);
* ``tables`` -- building those tables with the simulator (a layer above the models, connected to
  ``models.table_store`` here);
* ``analysis`` (comparisons, metrics), ``suite`` (the validation grid and its report; reads
  analysis), ``render`` (hair geometry, Mitsuba plugins and scenes), ``mitsuba`` (plugin registration);
* ``tools`` (the Mitsuba-traced peer, ``fiberlab bench``, the demo) and ``cli``, which nothing imports.
"""
from . import backend as _backend  # noqa: F401  (selects a usable libLLVM before Dr.Jit loads)

from .errors import FiberlabError
from .version import __version__
from .fiber import Fiber, deg
from .grid import LOBES


def __getattr__(name: str):
    # fl.models on first use: the model layer pulls in xarray and pandas (a fifth of a second), which
    # a command that only checks its arguments, or only simulates, does not need
    if name == "models":
        import importlib

        return importlib.import_module(".models", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _build_fiberlab2026_table(fiber, backend):
    from .tables.fiberlab2026 import build_table

    return build_table(fiber, backend=backend)


def _connect_tables() -> None:
    # the models read tables; building one simulates: the table store (models layer) gets its
    # builders from here, so that no module of the models imports the simulator
    from .models import table_store
    from .models.fiberlab2026.table import TABLE_KIND, TABLE_VERSION, FiberLab2026Table

    table_store.register(TABLE_KIND, _build_fiberlab2026_table, FiberLab2026Table.from_dataset, TABLE_VERSION)


_connect_tables()


def simulate(*args, **kwargs):
    """Ground-truth Monte Carlo simulation; see :func:`fiberlab.simulator.simulate`."""
    from .simulator import simulate as _simulate

    return _simulate(*args, **kwargs)


def save(ds, path, **kwargs):
    """Write a Dataset to ``path`` (.zarr directory by default, .nc for netCDF)."""
    from .io import save as _save

    return _save(ds, path, **kwargs)


def load(path):
    """Read a Dataset written by :func:`save`."""
    from .io import load as _load

    return _load(path)


def metrics(sim, models=None, **kwargs):
    """Every error measure of the models against a simulation, as the suite and ``fiberlab
    compare`` compute them; see :func:`fiberlab.analysis.metrics.model_metrics`."""
    from .analysis.metrics import model_metrics

    return model_metrics(sim, models, **kwargs)


__all__ = ["Fiber", "deg", "simulate", "save", "load", "metrics", "FiberlabError", "LOBES", "__version__", "models"]
