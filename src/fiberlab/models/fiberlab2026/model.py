"""fiberlab2026: the rough cylinder's own R lobe; TT and TRT shaped per azimuth by the simulator,
the simulator's lobe energies for all but R.

    S_R(w_i, w_o) = 1/2 int D F G1(i) G1(o) / (4 i.n_s) cos g dg      (derived, no fitted number)
    S_p(theta_i, theta_o, phi) = E_p(theta_i) M_p(theta_o | phi) n_p(phi | theta_i),   p = TT .. rest

* ``S_R``: single reflection from the rough (Beckmann / GGX), tilted-scale surface integrated over
  the offset h as the simulator traces it (:mod:`fiberlab.lobes.rough_reflection`: R_NODES
  Gauss-Legendre nodes centred on the half vector's peak along the arc); its energy is the
  derived integral, the simulator's R energy to the Monte Carlo noise (docs/fiberlab2026.md §2.5).
* ``E_p(theta_i)`` (fitted): the fraction of the incident power that leaves the fiber in lobe p (TT,
  TRT, TRRT, rest; the table holds R too, unused by the lobes) per absorption channel, measured by
  the project's simulator on the incidences of :func:`energy_nodes` per material
  (:class:`~.table.FiberLab2026Table`, built by :mod:`fiberlab.tables.fiberlab2026`; every channel
  from the same paths) and read linearly in theta_i. It holds what the smooth-fiber attenuation A(p, h) of d'Eon 2011 / nonsep misses: Fresnel and
  transmission averaged over the rough, tilted scales, Smith shadowing, and total internal
  reflection at tilted exits, which sends TT and TRT power into higher orders and out as loss
  (docs/fiberlab2026.md, measured).
* ``M_p(theta_o | phi)``: d'Eon's longitudinal function, a normalised density in theta_o (int M cos
  theta_o dtheta_o = 1 at every phi). TT and TRT (fitted, non-separable): the M whose mean and std
  of theta_o are those of the shape tally (a second node simulation imaged per azimuth bin,
  :class:`~.table.FiberLab2026Table`) in the folded bin of |phi|, read linearly in (theta_i, |phi|)
  (:mod:`fiberlab.lobes.longitudinal_moments`; :meth:`~.assembly.DenseTables.shape_tables`). TRRT d'Eon
  2011's; the rest lobe d'Eon's order-4 lobe.
* ``n_p(phi | theta_i)``: TT (fitted): the shape tally's azimuthal profile, its bins' powers read
  linearly in |phi| (a density: int n dphi = 1). TRT: nonsep's N_TRT (d'Eon's N_p from the
  material's AzimuthalTable, or the h-quadrature) at theta_d = (mean theta_o - theta_i) / 2 times
  the shape tally's power over N_TRT's per azimuth bin (fitted), divided by the product's integral.
  TRRT (derived shape): N_TRRT at its theta_d, divided by its integral over phi; the rest lobe is
  uniform in phi. The lobes' mean exit angles come from the energy simulation's theta_o profiles
  (:meth:`~.assembly.DenseTables.profile_theta_d`).

Hence int S_p dw = E_p(theta_i) exactly (up to float32) for p = TT .. rest, R integrates to the
derived energy (less the R_NODES rule's -0.3 .. -2.1 %), the white furnace is the simulator's total
escaping power (<= 1), and the lobe energies are the simulator's wherever the table resolves them.
The model reads a :class:`~.table.FiberLab2026Table` (given, a file, or built once per material
through :mod:`fiberlab.models.table_store`); it simulates nothing itself. Sampling is nonsep's
explicit sampler (:mod:`fiberlab.sampling.fixed_point`, exact pdf; R drawn from nonsep's R
proposal) with the eval / pdf weight, unbiased for these lobes because the pdf is the density drawn.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from ...cache import DeviceCopies
from ...errors import FiberlabError
from ...grid import LOBES
from ...lobes.azimuthal import azimuthal_scattering_sum, smooth_reflection_azimuth
from ...lobes.longitudinal import longitudinal_scattering
from ...lobes.nusselt import TTInverse
from ...lobes.rough_reflection import rough_reflection, rough_reflection_energy
from ...lobes.tables import cell, uniform_cell
from ...frame import wrap_pi
from ...microfacets import DISTRIBUTIONS
from .. import table_store
from ..base import BACKEND, DTYPE
from ..lobe_parts import Lobe, deon_lobes
from ..lobe_sum import ITERATIONS, N_NODES, ComposedModel
from ..nusselt_parts import V_MIN, NusseltCone
from ..options import Option
from .assembly import DenseTables
from .table import DENSE_NODES, FITTED_GEOMETRY, R_NODES, SAMPLED_ORDERS, SHAPE_BINS, TABLE_KIND, FiberLab2026Table

__all__ = ["FiberLab2026", "TalliedCone", "MICROFACETS_OPTION", "TABLE_OPTION"]

#: the microfacet distribution is the fiber's (its R lobe and the simulated energies follow it)
MICROFACETS_OPTION = Option("microfacets", str, DISTRIBUTIONS[0], "microfacet distribution of the fiber",
                            choices=DISTRIBUTIONS, applies="fiber")
#: a table file (fl.save of FiberLab2026Table.to_dataset, `fiberlab table`); none: the material's from the store
TABLE_OPTION = Option("table", str, None, "a table file of this fiber (`fiberlab table`); none: measured once "
                      "per material (and kept in $FIBERLAB_TABLE_CACHE when set)", optional=True,
                      also=(FiberLab2026Table,))


def _table_of(table, fiber, backend: str) -> FiberLab2026Table:
    """The model's table: ``table`` itself, the file it names, or the material's from the store."""
    if table is None:
        tab = table_store.table(TABLE_KIND, fiber, backend)
    elif isinstance(table, FiberLab2026Table):
        tab = table
    else:
        from ... import io

        tab = FiberLab2026Table.from_dataset(io.load(table), str(table))
    tab.check_fiber(fiber)
    if not tab.is_complete():
        raise FiberlabError("fiberlab2026 needs a complete table (every node built)")
    return tab


@dataclass(frozen=True)
class TalliedCone:
    """The longitudinal geometry of TT or TRT from the shape tally (a lobe part): (theta_cone, v) of
    the M whose mean and std of theta_o are the tallied ones in the folded azimuth bin of |phi|,
    read from the dense shape table at (theta_i, |phi|) (:meth:`FiberLab2026.shape_lookup`); outside
    Dr.Jit kernels, nonsep's geometry."""

    order: int
    lookup: object = field(compare=False)
    fallback: NusseltCone = field(compare=False)
    depends_on: frozenset = frozenset({"phi"})

    def cone_and_variance(self, theta_i, theta_o, phi):
        if dr.is_jit_v(theta_i):
            phi = phi + 0.0 * theta_i
            cone, sd = self.lookup(theta_i, phi, (f"cone{self.order}", f"sd{self.order}"))
            return cone, dr.maximum(sd * sd, V_MIN)
        return self.fallback.cone_and_variance(theta_i, theta_o, phi)

    def longitudinal(self, theta_i, theta_o, phi):
        cone, v = self.cone_and_variance(theta_i, theta_o, phi)
        return longitudinal_scattering(v, cone, theta_o)


class FiberLab2026(ComposedModel):
    """The rough cylinder's R, the simulator's lobe energies and the tallied shapes of TT and TRT
    (module docstring).

    ====== ============================================= =========================================
    order  longitudinal geometry (M_p; the sampler's)    S_p
    ====== ============================================= =========================================
    R      nonsep's cone (the sampler's proposal)        the rough reflection integral S_R
    TT     the shape tally's (:class:`TalliedCone`)      E_TT M_TT n_TT (tallied profile)
    TRT    the shape tally's (:class:`TalliedCone`)      E_TRT M_TRT N_TRT x tallied ratio
    TRRT   d'Eon's constant cone                         E_TRRT M_TRRT N_TRRT (normalised)
    rest   d'Eon's order-4 cone                          E_rest M_4 / (2 pi)
    ====== ============================================= =========================================

    Every azimuthal profile part is d'Eon's N_p (the sampler's proposal draws R .. order 4 and the
    closed-form tail from it).
    """

    name = "fiberlab2026"
    lobe_names = LOBES
    #: on an elliptical fiber its table is measured on the twisting fiber (orientation averaged)
    elliptical_fibers = True
    options = (N_NODES, DTYPE, BACKEND, ITERATIONS, MICROFACETS_OPTION, TABLE_OPTION)

    def __init__(self, fiber, *, n_nodes: int = 70, table=None, dtype: str = "float32", backend: str = "llvm"):
        # max_order = SAMPLED_ORDERS: the lobes use N_p for p <= 3 only (the rest lobe is uniform in
        # phi), so the azimuthal table holds orders 1..4 and the sampler's proposal draws R..TRRT,
        # order 4 and the closed-form tail above it
        super().__init__(fiber, n_nodes=n_nodes, max_order=SAMPLED_ORDERS, azimuthal="table", dtype=dtype,
                         backend=backend)
        #: the measured lobes (FiberLab2026Table): given, read from a file, or the material's from the table store
        self.energies_table = _table_of(TABLE_OPTION.check(table), self.fiber, backend)
        self._dense = None
        self._device = DeviceCopies()
        self.r_nodes = R_NODES

    def compose(self) -> dict[int, Lobe]:
        f = self.fiber
        lobes = deon_lobes(f, self.max_order)
        nonsep_cone = {p: NusseltCone(p, f.eta, f.beta, f.alpha, tables=True, tt_inverse=TTInverse(f.eta, self.backend))
                       for p in (0, 1, 2)}
        lobes[0] = Lobe(0, nonsep_cone[0], lobes[0].azimuthal)
        for p in FITTED_GEOMETRY:
            lobes[p] = Lobe(p, TalliedCone(p, self.shape_lookup, nonsep_cone[p]), lobes[p].azimuthal)
        return lobes

    def prepare(self, call: str) -> None:
        super().prepare(call)
        self._weight_data(self.Float)
        self._shape_data(self.Float)

    def describe(self) -> dict:
        t = self.energies_table
        return {"energy_nodes": int(t.theta.size), "rays_per_node": int(t.rays), "n_nodes": self.n_nodes}

    @property
    def dense(self) -> DenseTables:
        """The table assembled into what the kernels and the image read (built on first use)."""
        if self._dense is None:
            variances = {p: self.azimuthal_variance(p) for p in range(1, self.max_order + 1)}
            self._dense = DenseTables(self.energies_table, self.table, self.n_nodes, variances, self.Float,
                                      self.mod.Float64)
        return self._dense

    # -- kernel lookups -------------------------------------------------------------------------------
    def azimuthal_profiles(self, theta_i, phi) -> dict[int, list]:
        """{p: [N_p(phi, theta_d,p) per channel]} for p = 0 (smooth R, one entry per channel) .. 3,
        unnormalised, theta_d,p of :meth:`profile_theta_d` read from the dense table."""
        f = self.fiber
        n = len(f.mu_a)
        td = self.theta_d_at(theta_i)
        tab, quad = self.dense.profile_orders()
        out = {}
        for p in tab:
            if p != 1:
                out.update(self.table.orders_at([p], phi, dr.cos(td[p])))
        for p in quad:
            if p != 1:
                out[p] = azimuthal_scattering_sum([(p, self.azimuthal_variance(p), None)], phi, td[p], f.eta,
                                                  list(f.mu_a), self.n_nodes)
        if self.dense.tallied_trt:
            n_tt, n_trt = self.shape_lookup(theta_i, phi, ("n1", "n2"))
            out[2] = [n_trt] * n
        else:
            n_tt, ratio = self.shape_lookup(theta_i, phi, ("n1", "ratio2"))
            out[2] = [v * ratio for v in out[2]]
        out[1] = [n_tt] * n
        out[0] = [smooth_reflection_azimuth(phi, td[0], f.eta)] * n
        return out

    def _weight_data(self, Float):
        def build():
            td = self.dense.profile_theta_d(np.linspace(-0.5 * math.pi, 0.5 * math.pi, DENSE_NODES))
            data = (Float(self.dense.lobe_weights.ravel()), Float(td.ravel()))
            dr.eval(data)
            return data
        return self._device.get(("weights", Float), build)

    def _dense_at(self, theta_i, data, rows: int) -> list:
        """Linear reads of ``rows`` consecutive DENSE_NODES-node rows of ``data`` at theta_i."""
        Float = type(theta_i)
        n = DENSE_NODES
        i, f = uniform_cell(theta_i, -0.5 * math.pi, 0.5 * math.pi, n)
        out = []
        for r in range(rows):
            a = dr.gather(Float, data, i + r * n)
            b = dr.gather(Float, data, i + (r * n + 1))
            out.append(dr.fma(f, b - a, a))
        return out

    def theta_d_at(self, theta_i) -> list:
        """[theta_d,p(theta_i) for p = 0..3] (:meth:`profile_theta_d`, linear on the dense table)."""
        return self._dense_at(theta_i, self._weight_data(type(theta_i))[1], 4)

    def weights_at(self, theta_i) -> list[list]:
        """[[W_p,c(theta_i) per channel] per lobe] (linear in theta_i on the dense table)."""
        n_mu = len(self.fiber.mu_a)
        flat = self._dense_at(theta_i, self._weight_data(type(theta_i))[0], len(LOBES) * n_mu)
        return [flat[li * n_mu:(li + 1) * n_mu] for li in range(len(LOBES))]

    #: the rows of the kernels' shape table, in order
    SHAPE_ROWS = ("cone1", "sd1", "cone2", "sd2", "n1", "ratio2", "n2")

    def _shape_data(self, Float):
        def build():
            d = self.dense.dense_shapes
            rows = {"cone1": d[1][0], "sd1": np.sqrt(d[1][1]), "cone2": d[2][0], "sd2": np.sqrt(d[2][1]),
                    "n1": d["n1"], "ratio2": d["ratio2"], "n2": d["n2"]}
            data = Float(np.concatenate([rows[r].ravel() for r in self.SHAPE_ROWS]))
            dr.eval(data)
            return data
        return self._device.get(("shapes", Float), build)

    def shape_lookup(self, theta_i, phi, rows) -> list:
        """The shape table's ``rows`` (names of SHAPE_ROWS) at (theta_i, |phi|): bilinear, linear in
        theta_i on the DENSE_NODES nodes and in |phi| between the bins' centres (constant beyond)."""
        Float = type(theta_i)
        data = self._shape_data(Float)
        n, nb = DENSE_NODES, SHAPE_BINS
        i, ft = uniform_cell(theta_i, -0.5 * math.pi, 0.5 * math.pi, n)
        j, fp = cell(dr.clip(dr.abs(wrap_pi(phi)) * (nb / math.pi) - 0.5, 0.0, nb - 1.0), nb)
        base = i * nb + j
        out = []
        for r in rows:
            k = base + self.SHAPE_ROWS.index(r) * (n * nb)
            a0, a1 = dr.gather(Float, data, k), dr.gather(Float, data, k + 1)
            b0, b1 = dr.gather(Float, data, k + nb), dr.gather(Float, data, k + (nb + 1))
            out.append(dr.lerp(dr.lerp(a0, a1, fp), dr.lerp(b0, b1, fp), ft))
        return out

    # -- evaluation ------------------------------------------------------------------------------------
    def lobes_2026(self, theta_i, theta_o, phi, ms=None, weights=None, profiles=None, reflection=None,
                   names=("R", "TT", "TRT", "TRRT", "rest")) -> dict[str, list]:
        """{lobe: [S per channel]} for the lobes ``names`` (no dr.eval: one kernel); ``ms`` = [M_0 ..
        M_{P+1}] if known; ``weights``: (lobe, channel) numbers of :meth:`weights_for` and
        ``profiles``: {p: [n_p per channel]} where every lane has the same theta_i (an image); else
        both are read from the material's tables. ``reflection``: S_R if already computed."""
        Float = self.Float
        theta_i, theta_o, phi = Float(theta_i), Float(theta_o), Float(phi)

        def M(p):
            return ms[p] if ms is not None else self.longitudinal(p, theta_i, theta_o, phi)
        # the weights of one incidence as opaque values: as literals, every theta_i would compile new kernels
        W = (self.weights_at(theta_i) if weights is None else
             [[dr.opaque(type(phi), float(w)) for w in row] for row in weights])
        N = self.azimuthal_profiles(theta_i, phi) if profiles is None else profiles
        out = {}
        if "R" in names:
            r = self.reflection(theta_i, theta_o, phi) if reflection is None else reflection
            out["R"] = [r] * len(self.fiber.mu_a)
        for p, name in enumerate(("TT", "TRT", "TRRT"), start=1):
            if name in names:
                m = M(p)
                out[name] = [m * (n * w) for n, w in zip(N[p], W[p])]
        if "rest" in names:
            m_rest = M(4)
            out["rest"] = [m_rest * w for w in W[4]]
        return out

    def reflection(self, theta_i, theta_o, phi):
        """S_R: single reflection from the rough, tilted-scale surface integrated over the offset h
        (:func:`~fiberlab.lobes.rough_reflection.rough_reflection`, R_NODES nodes), the simulator's R
        lobe in shape and energy (the same for every absorption channel)."""
        f = self.fiber
        return rough_reflection(theta_i, theta_o, phi, f.eta, f.beta, f.alpha, f.microfacets, self.r_nodes)

    def reflection_energy(self, theta_i: float) -> float:
        """int S_R dw at one incidence, integrated over the tracer's own variables (offset h and
        facet slopes; :func:`~fiberlab.lobes.rough_reflection.rough_reflection_energy`, float64):
        the R lobe's energy, the simulator's to its noise (docs/fiberlab2026.md §2.5)."""
        f = self.fiber
        return rough_reflection_energy(self.mod.Float64, float(theta_i), f.eta, f.beta, f.alpha, f.microfacets)

    def lobes_with(self, theta_i, theta_o, phi, ms=None) -> dict[str, list]:
        return self.lobes_2026(theta_i, theta_o, phi, ms)

    def image(self, theta_i: float, resolution=(400, 100), supersample: int = 3, phi_i=0.0):
        """:meth:`FiberModel.image` by fiberlab2026's own image path (:func:`.image.image`); an
        elliptical fiber's tables are the twisting fiber's, whatever ``phi_i``."""
        from .image import image

        return image(self, theta_i, resolution, supersample, phi_i)
