"""The non-separable fiber model of E. d'Eon, S. Marschner, J. Hanika, "A Fiber Scattering Model
with Non-Separable Lobes" (2014).

    S_p(theta_i, theta_o, phi) = M(v_p(phi), theta_cone,p(phi), theta_o) N_p(phi)

The longitudinal cone angle and variance of R and TT depend on the azimuth phi through the offset h
(paper §2.3-2.4); TRT takes them at h = 0 and stays separable (§2.5). Cone angles and widths come
from the Nusselt-disk maps of §2.2 (:mod:`fiberlab.lobes.nusselt`, which also records where the
printed maps have the tilt sign flipped); N_p is d'Eon 2011's azimuthal function (paper eq. 4).

========== =====================================================================================
lobe       model
========== =====================================================================================
R          theta_cone from F_R at h = -sin(phi/2) (paper §2.3); v_R from the widths variant;
           N_R = 1/4 cos(phi/2) F, no azimuthal roughness (paper: "like d'Eon 2011")
TT         h from inverting Phi(1, h; eta'(theta_d)) = phi; theta_cone = asin x_TT (TIR at the exit:
           -sign(theta_i) pi/2, paper §2.4); v_TT from the widths variant; N_TT with v_1,N = beta^2/2
TRT        theta_cone and v at h = 0 (separable, §2.5); N_TRT with v_2,N = 2 beta^2
TRRT, rest the paper gives no lobes beyond TRT: d'Eon 2011's parts (``models/lobe_parts.py``),
           identical to the baseline's, so comparisons isolate the paper's three new lobes
========== =====================================================================================

Options: ``widths`` = "derived" (default; sqrt(v) = (beta/sqrt 2) |dx/dalpha| / cos theta_cone from
the exact derivative of the composed maps) or "printed" (the formulas as read in the paper; its TT
width is garbled, see docs/nonseparable.md for the measurement that picked the default);
``n_nodes`` (Gauss-Legendre nodes, 70 as in the paper); ``max_order`` (for the d'Eon tail);
``azimuthal`` = "table" (default: N_TT and N_TRT from the d'Eon tail's AzimuthalTable -- S_TT =
M_TT(phi, theta_o) N_TT(phi, theta_d) still factors because M_TT does not depend on h -- all lobes
in one kernel, and TT's h(phi) by 1 (float32) or 2 (float64) Newton steps from a tabulated guess (:class:`~fiberlab.lobes.nusselt.TTInverse`)
instead of the 12-step safeguarded solve: same h to 3e-6 / 1e-12) or "quadrature" (the
h-quadrature at every evaluation and the 12-step solve: the reference).
"""
from __future__ import annotations

from ..grid import LOBES
from ..lobes.nusselt import TT_NEWTON_STEPS, WIDTHS, TTInverse
from .lobe_parts import Lobe, deon_lobes
from .lobe_sum import ProductModel
from .options import Option

#: the two readings of the paper's widths (module docstring)
WIDTHS_OPTION = Option("widths", str, "derived", "lobe widths of R, TT, TRT: derived from the maps, or as printed",
                       choices=WIDTHS)
from .nusselt_parts import V_MIN, NusseltCone

__all__ = ["NonSeparable", "WIDTHS", "V_MIN", "TT_NEWTON_STEPS"]


class NonSeparable(ProductModel):
    """The paper's R, TT and TRT lobes plus d'Eon 2011 higher orders (module docstring).

    ========== ============================================ ======================================
    order      longitudinal geometry                        azimuthal profile
    ========== ============================================ ======================================
    R, TT, TRT the Nusselt-disk cones and widths            d'Eon's N_p
               (:class:`~.nusselt_parts.NusseltCone`)
    TRRT ..    d'Eon's constant cone and width              d'Eon's N_p
    ========== ============================================ ======================================
    """

    name = "nonsep"
    lobe_names = LOBES
    options = (WIDTHS_OPTION,) + ProductModel.options

    def __init__(self, fiber, *, widths: str = "derived", n_nodes: int = 70, max_order: int | None = None,
                 azimuthal: str = "table", dtype: str = "float32", backend: str = "llvm"):
        self.widths = WIDTHS_OPTION.check(widths)
        super().__init__(fiber, n_nodes=n_nodes, max_order=max_order, azimuthal=azimuthal, dtype=dtype,
                         backend=backend)

    def compose(self) -> dict[int, Lobe]:
        f = self.fiber
        # the kernels' faster forms (tabulated TT inverse and TRT geometry, the cone cosines) on the
        # table path; the quadrature path is the reference and evaluates the exact maps
        fast = self.azimuthal == "table"
        tt_inverse = TTInverse(f.eta, self.backend)
        lobes = deon_lobes(f, self.max_order, cos_from_incidence=fast and self.widths == "derived")
        for p in (0, 1, 2):
            cone = NusseltCone(p, f.eta, f.beta, f.alpha, widths=self.widths, tables=fast, cone_cosine=fast,
                               tt_inverse=tt_inverse)
            lobes[p] = Lobe(p, cone, lobes[p].azimuthal)
        return lobes

    def describe(self) -> dict:
        return {"widths": self.widths, **super().describe()}
