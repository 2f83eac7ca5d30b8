"""The lat-long grid on which the simulator tallies and the models are imaged.

phi (azimuth, phi_o - phi_i) spans [-pi, pi) in n_phi equal bins; theta_o spans [-pi/2, pi/2] in
n_theta equal bins, as in the paper's figures. A bin's solid angle is
d_phi * (sin theta_hi - sin theta_lo).
"""
from __future__ import annotations

from dataclasses import dataclass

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
