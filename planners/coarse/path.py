"""The coarse search's output: :class:`CoarsePath` (the sampled path of P) and
:class:`SearchResult` (status, path, expansions, diagnostics)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..datatypes import PlanStatus

__all__ = ["CoarsePath", "SearchResult"]


@dataclass(frozen=True, eq=False)
class CoarsePath:
    """The hybrid A* path of P, densely sampled (every ``path_step`` metres of travel or less).

    ``poses`` (M, 3) as (x, y, theta) with theta continuous; ``directions`` (M,) +1/-1, the gear
    of the motion from sample i to i+1 (the last repeats); ``phi`` (M,) steering angle of that
    motion [rad]; ``s`` (M,) travel of P from the start [m], non-decreasing; ``discs_fit`` (M,)
    whether the paper's two-disc cover misses the obstacles at that pose; ``gear_changes``:
    indices of the samples where the direction changes (cusps, where the car stops).
    """

    poses: np.ndarray
    directions: np.ndarray
    phi: np.ndarray
    s: np.ndarray
    discs_fit: np.ndarray
    gear_changes: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        poses = np.array(self.poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 2:
            raise ValueError(f"CoarsePath.poses must be (M >= 2, 3), got {poses.shape}")
        m = poses.shape[0]
        d = np.array(self.directions, dtype=int)
        phi = np.array(self.phi, dtype=float)
        s = np.array(self.s, dtype=float)
        fit = np.array(self.discs_fit, dtype=bool)
        for name, arr in (("directions", d), ("phi", phi), ("s", s), ("discs_fit", fit)):
            if arr.shape != (m,):
                raise ValueError(f"CoarsePath.{name} must have shape ({m},), got {arr.shape}")
        if not np.all(np.isin(d, (-1, 1))):
            raise ValueError(f"CoarsePath.directions must be +1 or -1, got {np.unique(d)}")
        if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(phi)) and np.all(np.isfinite(s))):
            raise ValueError("CoarsePath holds non-finite values")
        if np.any(np.diff(s) < -1e-12):
            raise ValueError("CoarsePath.s must be non-decreasing")
        gc = tuple(int(i) for i in np.nonzero(d[1:] != d[:-1])[0] + 1)
        for arr in (poses, d, phi, s, fit):
            arr.setflags(write=False)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "phi", phi)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "discs_fit", fit)
        object.__setattr__(self, "gear_changes", gc)

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def length(self) -> float:
        """Total travel of P [m]."""
        return float(self.s[-1] - self.s[0])

    @property
    def n_gear_changes(self) -> int:
        return len(self.gear_changes)

    @property
    def disc_fit_fraction(self) -> float:
        return float(np.mean(self.discs_fit))

    def segments(self) -> list[tuple[int, int, int]]:
        """Stretches of one gear: (first sample, last sample, direction), cusps shared."""
        cuts = [0, *self.gear_changes, len(self) - 1]
        return [(a, b, int(self.directions[a])) for a, b in zip(cuts, cuts[1:], strict=False)]

    def shifted(self, dx: float, dy: float) -> CoarsePath:
        p = self.poses.copy()
        p[:, 0] += dx
        p[:, 1] += dy
        return CoarsePath(p, self.directions, self.phi, self.s, self.discs_fit)

    def __repr__(self) -> str:
        return (
            f"CoarsePath(M={len(self)}, length={self.length:.3f}, "
            f"gear_changes={self.n_gear_changes}, disc_fit={self.disc_fit_fraction:.2f})"
        )


@dataclass(frozen=True, eq=False)
class SearchResult:
    """Outcome of one hybrid A* search: ``status`` OK with a ``path``, or a failure status."""

    status: PlanStatus
    path: CoarsePath | None
    expansions: int
    message: str = ""
    info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status is PlanStatus.OK
