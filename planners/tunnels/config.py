"""Settings and result of the tunnel stage: :class:`TunnelConfig` and :class:`TunnelSet`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..datatypes import Tunnel
from ..validation import check_int, check_number, check_type

__all__ = ["TunnelConfig", "TunnelSet", "FORMS", "CORNER_LABELS"]

FORMS = ("discs", "footprint", "mixed")
CORNER_LABELS = ("corner RR", "corner FR", "corner FL", "corner RL")
_OWNER = "TunnelConfig"


@dataclass(frozen=True)
class TunnelConfig:
    """Settings of the tunnel stage (Table I defaults).

    ``n_boxes``: N_R + 1 representative boxes per tunnel (61). ``step``: Delta_s (m, 0.1).
    ``l_limit``: L_limit (m, 8.0). ``n_discs``: discs of the cover (2, the paper's).
    ``margin``: extra clearance (m) every box keeps: ``R + margin`` from the obstacles for
    discs, ``margin`` for the footprint form (0: exactly the paper's dilated map).
    ``fit_margin``: in the automatic choice, a node uses discs only where each disc centre
    is at least ``R + margin + fit_margin`` from the obstacles (a disc node closer than that
    gets a box too thin to move in).
    ``fill`` (beyond the paper; footprint boxes only): after Algorithm 1 each side of a box that
    stopped at an obstacle moves on by the part of a step ``Delta_s`` that is still free, less
    ``fill_gap`` (m). Algorithm 1 leaves up to ``Delta_s`` unused on every such side; in a slot
    with less than that to spare on all four sides its box is the bare car and pins the node
    to its reference pose. The paper's disc boxes are always grown exactly as Algorithm 1 says.
    """

    n_boxes: int = 61
    step: float = 0.1
    l_limit: float = 8.0
    n_discs: int = 2
    margin: float = 0.0
    fit_margin: float = 0.1
    fill: bool = True
    fill_gap: float = 1e-3

    def __post_init__(self) -> None:
        check_int(_OWNER, "n_boxes", self.n_boxes, lo=2)
        check_int(_OWNER, "n_discs", self.n_discs, lo=1)
        for name in ("step", "l_limit"):
            check_number(_OWNER, name, getattr(self, name), lo=0, lo_open=True)
        check_type(_OWNER, "fill", self.fill, (bool, np.bool_))
        for name in ("margin", "fit_margin", "fill_gap"):
            check_number(_OWNER, name, getattr(self, name), lo=0)
        if self.step > self.l_limit:
            raise ValueError(
                f"TunnelConfig.step ({self.step!r}) must not exceed l_limit ({self.l_limit!r})"
            )

    @property
    def n_r(self) -> int:
        """N_R (boxes minus one)."""
        return self.n_boxes - 1

    @property
    def max_steps(self) -> int:
        """Steps after which a direction is dropped: the first count with count * step > l_limit."""
        return int(math.floor(self.l_limit / self.step + 1e-9)) + 1


@dataclass(frozen=True, eq=False)
class TunnelSet:
    """The tunnels of one case: what the OCP constrains and what the figures draw.

    ``tunnels``: the disc tunnels (rear disc first, labelled "disc j") followed, when the
    footprint form is used anywhere, by four corner tunnels (the same box, one per corner).
    ``active`` (n_tunnels, N_R+1): which boxes constrain their point. ``node_form`` (N_R+1,):
    "discs" or "footprint" per node. ``times`` (N_R+1,) and ``poses`` (N_R+1, 3): the
    representative times and reference poses of P. ``frames`` / ``extents``: each box as its
    local frame and (x_lo, x_hi, y_lo, y_hi), shapes (n_tunnels, N_R+1, 3) / (..., 4).
    ``fits`` (N_R+1,): where every disc centre keeps ``R + margin`` (the paper's form applies).
    """

    form: str
    tunnels: tuple[Tunnel, ...]
    active: np.ndarray
    node_form: np.ndarray
    times: np.ndarray
    poses: np.ndarray
    frames: np.ndarray
    extents: np.ndarray
    fits: np.ndarray
    core_ok: np.ndarray
    n_discs: int
    radius: float
    config: TunnelConfig

    @property
    def n_boxes(self) -> int:
        return int(self.times.shape[0])

    @property
    def ok(self) -> bool:
        """Every active box contains its core (no node lies inside the dilated map)."""
        return bool(np.all(self.core_ok))

    @property
    def n_footprint_nodes(self) -> int:
        return int(np.count_nonzero(self.node_form == "footprint"))
