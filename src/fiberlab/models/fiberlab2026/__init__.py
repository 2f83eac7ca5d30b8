"""fiberlab2026: the rough cylinder's own R lobe; TT and TRT shaped per azimuth by the simulator, the
simulator's lobe energies for all but R (docs/fiberlab2026.md; the model's formulas: :mod:`.model`).

One module per job:

========== =================================================================================
table      the measured lobes of one material as a data object with a file format
           (:class:`FiberLab2026Table`; built by :mod:`fiberlab.tables.fiberlab2026`, a layer above)
assembly   the table assembled in NumPy into what the kernels and the image read (:class:`~.assembly.DenseTables`)
model      the model: its lobe parts, the kernels' table lookups and its lobes (:class:`FiberLab2026`)
image      its image path at one incidence
========== =================================================================================

The table (NumPy only) is imported with the package; the model (Dr.Jit) on first use.
"""
from .table import *  # noqa: F401,F403  (the table's constants and readers)
from .table import __all__ as _table_names

_MODEL_NAMES = ("FiberLab2026", "TalliedCone", "MICROFACETS_OPTION", "TABLE_OPTION")
__all__ = [*_MODEL_NAMES, *_table_names]


def __getattr__(name: str):
    if name in _MODEL_NAMES:
        from . import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
