"""Scene generators of the planner: parking tasks drawn at random, as :class:`Scenario` s.

:func:`lot_scenario` (``planners.scenes.lot``) draws a real-lot-like scene: rows of parked
cars, aisles, a free bay or kerb slot, in an arbitrary world frame.
"""

from .lot import LOT_COUNT, LOT_SEED, lot_scenario, lot_seed, write_lot_set

__all__ = ["lot_scenario", "lot_seed", "write_lot_set", "LOT_SEED", "LOT_COUNT"]
