"""The lat-long grid on which the simulator tallies and the models are imaged.

phi (azimuth, phi_o - phi_i) spans [-pi, pi) in n_phi equal bins; theta_o spans [-pi/2, pi/2] in
n_theta equal bins, as in the paper's figures. A bin's solid angle is
d_phi * (sin theta_hi - sin theta_lo).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import numpy as np

LOBES = ("R", "TT", "TRT", "TRRT", "rest")
DEFAULT_RESOLUTION = (400, 100)  # (n_phi, n_theta)


@dataclass(frozen=True)
class LatLong:
    n_phi: int
    n_theta: int

    @property
    def phi_edges(self) -> np.ndarray:
        return np.linspace(-np.pi, np.pi, self.n_phi + 1)

    @property
    def theta_edges(self) -> np.ndarray:
        return np.linspace(-np.pi / 2, np.pi / 2, self.n_theta + 1)

    @property
    def phi(self) -> np.ndarray:
        e = self.phi_edges
        return 0.5 * (e[1:] + e[:-1])

    @property
    def theta(self) -> np.ndarray:
        e = self.theta_edges
        return 0.5 * (e[1:] + e[:-1])

    @property
    def solid_angle(self) -> np.ndarray:
        """Solid angle of one bin in each theta row, shape (n_theta,)."""
        return (2 * np.pi / self.n_phi) * np.diff(np.sin(self.theta_edges))

    def coords(self) -> dict:
        return {"theta_o": self.theta, "phi": self.phi}


def bin_index(w, grid: LatLong, UInt32):
    """The bin (theta_o row-major, then phi) of the unit direction ``w`` = (x, y, z) on ``grid``,
    as the simulator tallies it (phi_i = 0: phi = atan2(z, y)); directions on an edge go to the
    upper bin, the poles to the first and last rows."""
    theta_o = dr.asin(dr.clip(w[0], -1.0, 1.0))
    phi = dr.atan2(w[2], w[1])
    i_t = UInt32(dr.clip(dr.floor((theta_o * dr.inv_pi + 0.5) * grid.n_theta), 0, grid.n_theta - 1))
    i_p = UInt32(dr.clip(dr.floor((phi * dr.inv_two_pi + 0.5) * grid.n_phi), 0, grid.n_phi - 1))
    return i_t * grid.n_phi + i_p
