"""Vehicle geometry and motion limits (Table I of the paper, and the TPCAP competition preset).

All lengths in metres, angles in radians, time in seconds. The reference point P is the
mid-point of the rear axle; the body extends ``rear_hang`` behind it and
``wheelbase + front_hang`` ahead of it, ``width / 2`` to each side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .validation import check_number

__all__ = ["VehicleParams", "PRESETS", "preset"]


@dataclass(frozen=True)
class VehicleParams:
    """Car-like vehicle: geometry (Fig. 2 of the paper) and the bounds of eq. (2).

    Defaults are Table I of the paper. ``VehicleParams.tpcap()`` gives the TPCAP competition
    limits (v_max 2.5 m/s, a_max 1 m/s^2, the rest as Table I).
    """

    front_hang: float = 0.96  # L_F
    wheelbase: float = 2.80  # L_W
    rear_hang: float = 0.929  # L_R
    width: float = 1.942  # L_B
    a_max: float = 4.0  # |a| <= a_max            [m/s^2]
    v_max: float = 3.0  # |v| <= v_max            [m/s]
    phi_max: float = 0.70  # |phi| <= Phi_max       [rad]
    omega_max: float = 0.5  # |omega| <= Omega_max   [rad/s]

    def __post_init__(self) -> None:
        for name in (
            "front_hang",
            "wheelbase",
            "rear_hang",
            "width",
            "a_max",
            "v_max",
            "phi_max",
            "omega_max",
        ):
            check_number("VehicleParams", name, getattr(self, name), lo=0, lo_open=True)
        if self.phi_max >= math.pi / 2:
            raise ValueError(f"VehicleParams.phi_max must be below pi/2, got {self.phi_max!r}")

    # ----------------------------------------------------------------- presets
    @classmethod
    def paper(cls) -> VehicleParams:
        """Table I of the paper."""
        return cls()

    @classmethod
    def tpcap(cls) -> VehicleParams:
        """TPCAP competition limits: v_max 2.5 m/s, a_max 1 m/s^2, others as Table I."""
        return cls(v_max=2.5, a_max=1.0)

    def with_(self, **changes: float) -> VehicleParams:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def grown(self, margin: float) -> VehicleParams:
        """The same car with its body rectangle grown by ``margin`` (m) on every side: the
        kinematics (wheelbase, limits) are unchanged, so a trajectory that keeps the grown
        rectangle clear of the obstacles keeps the real one ``margin`` away from them."""
        m = check_number("VehicleParams.grown", "margin", margin, lo=0.0)
        if m == 0.0:
            return self
        return replace(
            self,
            front_hang=self.front_hang + m,
            rear_hang=self.rear_hang + m,
            width=self.width + 2.0 * m,
        )

    # ----------------------------------------------------------- derived values
    @property
    def length(self) -> float:
        """Body length L_R + L_W + L_F."""
        return self.rear_hang + self.wheelbase + self.front_hang

    @property
    def min_turn_radius(self) -> float:
        """Turning radius of P at full steer, L_W / tan(Phi_max)."""
        return self.wheelbase / math.tan(self.phi_max)

    @property
    def max_curvature(self) -> float:
        return math.tan(self.phi_max) / self.wheelbase

    @property
    def centre_offset(self) -> float:
        """Distance from P to the geometric centre of the body, along the heading."""
        return (self.wheelbase + self.front_hang - self.rear_hang) / 2.0

    @property
    def half_diagonal(self) -> float:
        return 0.5 * math.hypot(self.length, self.width)

    def disc_offsets(self, n: int = 2) -> np.ndarray:
        """Offsets along the heading from P of ``n`` equal discs covering the body.

        The body is cut into ``n`` equal slices; disc ``j`` sits at the centre of slice ``j``
        (rear to front). For ``n = 2`` these are the quartile points of eq. (6a):
        (L_W + L_F - 3 L_R)/4 and (3 L_W + 3 L_F - L_R)/4 — returned rear first.
        """
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"number of discs must be a positive integer, got {n!r}")
        seg = self.length / n
        return -self.rear_hang + seg * (np.arange(n) + 0.5)

    def disc_radius(self, n: int = 2) -> float:
        """Radius of each of ``n`` equal covering discs; eq. (6b) for ``n = 2``."""
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"number of discs must be a positive integer, got {n!r}")
        return 0.5 * math.hypot(self.length / n, self.width)

    def body_box(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """The body rectangle in the vehicle frame: (x_min, x_max, y_min, y_max), P at origin."""
        return (
            -self.rear_hang - margin,
            self.wheelbase + self.front_hang + margin,
            -self.width / 2.0 - margin,
            self.width / 2.0 + margin,
        )


PRESETS = {"paper": VehicleParams.paper, "tpcap": VehicleParams.tpcap}


def preset(name: str) -> VehicleParams:
    """``"paper"`` (Table I) or ``"tpcap"`` (competition limits)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(
            f"unknown vehicle preset {name!r}; choose one of {sorted(PRESETS)}"
        ) from None
