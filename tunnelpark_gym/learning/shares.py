"""How a DAgger round shares its rollouts (:attr:`tunnelpark_gym.learning.dagger.DaggerConfig.
family_weights`): equally, by each family's last validation failure, or by each (family,
difficulty) cell's, with each cell's rollouts at its difficulty (:func:`round_plan`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["FAMILY_WEIGHTS", "cell_name", "family_shares", "round_plan", "round_shares"]

#: how a round shares its rollouts between the families (:attr:`DaggerConfig.family_weights`)
FAMILY_WEIGHTS = ("equal", "weakest", "weakest-cell")

#: the most rollouts of one family in a round (``data_seeds``' stage size)
MAX_PER_FAMILY = 1000


def cell_name(family: str, difficulty: float) -> str:
    """The name of a (family, difficulty) cell: ``"parallel@0.9"``."""
    return f"{family}@{difficulty:g}"


def family_shares(failure: dict[str, float], families, total: int, floor: float = 0.25) -> dict:
    """Episodes per family for one round of ``total`` rollouts, in proportion to each family's
    ``failure`` rate (1 - success), each family's weight at least ``floor`` times the mean
    (so a family that looks solved is still watched); a family without a figure (NaN or
    missing) weighs as the mean. The counts add up to ``total``, each at least 1 where
    ``total >= len(families)``."""
    fams = list(families)
    rates = [failure.get(f, math.nan) for f in fams]
    known = [r for r in rates if math.isfinite(r)]
    mean = float(np.mean(known)) if known and np.mean(known) > 0 else 1.0
    w = np.array([r if math.isfinite(r) else mean for r in rates], dtype=float)
    w = np.maximum(w, floor * max(mean, 1e-9))
    raw = total * w / w.sum()
    n = np.floor(raw).astype(int)
    if total >= len(fams):
        n = np.maximum(n, 1)
    while n.sum() > total:  # the floor of 1 can overshoot: take from the largest
        n[int(np.argmax(n))] -= 1
    for i in np.argsort(-(raw - np.floor(raw))):  # largest remainders first
        if n.sum() >= total:
            break
        n[i] += 1
    return {f: int(k) for f, k in zip(fams, n, strict=True)}


def round_plan(config, stats: Sequence) -> dict[str, list[float]]:
    """The difficulty of each rollout of the next round, per family, for a
    :class:`~tunnelpark_gym.learning.dagger.DaggerConfig` ``config`` after the rounds ``stats``
    (:class:`~tunnelpark_gym.learning.dagger.RoundStats`): the families' shares
    (:func:`round_shares`) with the difficulties in turn, or with ``"weakest-cell"`` the
    cells' shares by the last validation of each cell (equal before any)."""
    if config.family_weights != "weakest-cell":
        shares = round_shares(config, stats)
        return {f: [config.rollout_difficulty(j) for j in range(n)] for f, n in shares.items()}
    fams, diffs = config.families, config.cell_difficulties
    cells = [(f, d) for f in fams for d in diffs]
    last = stats[-1].eval_cells if stats else {}
    failure = {cell_name(f, d): 1.0 - last[cell_name(f, d)] for f, d in cells
               if cell_name(f, d) in last}  # fmt: skip
    shares = family_shares(failure, [cell_name(f, d) for f, d in cells],
                           config.episodes_per_round * len(fams))  # fmt: skip
    plan: dict[str, list[float]] = {f: [] for f in fams}
    for f, d in cells:
        plan[f] += [d] * shares[cell_name(f, d)]
    for f in fams:
        plan[f] = plan[f][:MAX_PER_FAMILY]
    return plan


def round_shares(config, stats: Sequence) -> dict[str, int]:
    """Rollouts per family of the next round: equal, or by the last failure rates measured
    (the last round's validation where it was evaluated, else its rollouts' success)."""
    fams = config.families
    if config.family_weights == "equal" or not stats:
        return {f: config.episodes_per_round for f in fams}
    last = stats[-1]
    success = last.eval_success or last.rollout_success
    failure = {f: 1.0 - success[f] for f in fams if f in success}
    shares = family_shares(failure, fams, config.episodes_per_round * len(fams))
    return {f: min(n, MAX_PER_FAMILY) for f, n in shares.items()}
