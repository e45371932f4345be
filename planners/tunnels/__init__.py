"""Disc references and representative boxes (Section III of the paper, Algorithm 1).

Two forms of tunnel, both grown by Algorithm 1 exactly as the paper writes it:

- **discs** (the paper's): the ``n`` covering discs of eq. (6a)/(6b) (``n = 2`` is the paper's)
  shrink to their centres and the obstacles dilate by the disc radius ``R``. For each disc, the
  ``N_R + 1`` representative nodes are its centre at ``t_k = k * t~_f / N_R`` along Traj_P; the
  core of box k is the node (a point) and the box axes follow the finite-difference heading
  ``theta_f(t_k)`` of the disc's reference trajectory. A trial strip "does not overlap the dilated
  map" exactly when its distance to the original obstacles (and the region edge) is at least
  ``R``, which is what is tested here, exactly, for oriented rectangles.
- **footprint** (beyond the paper, for slots no disc cover fits): the core of box k is the exact
  car rectangle at the reference pose of node k, the box axes follow the car's heading, the map
  is the original (undilated) one, and the OCP holds the car's four corners inside the box.
  A box is convex and contains the four corners, so it contains the whole car.

Algorithm 1 (per node): directions ``theta_f + j pi/2`` (j = 0..3); Omega = {0,1,2,3};
``length = 0``; while Omega is not empty, for each j in Omega in order: expand the approved
region by ``Delta_s`` in direction j (the trial strip); if the strip misses the (dilated) map,
accept it and ``length_j += Delta_s``, and drop j once ``length_j > L_limit``; otherwise drop j.
As written, a direction stops at the first length beyond ``L_limit``: every length is at most
``L_limit + Delta_s``. The loop runs over all nodes at once: each round-robin step tests the
trial strips of every node still growing in that direction in one vectorised call.

Rooms: ``config`` (TunnelConfig, TunnelSet), ``references`` (node times, disc references),
``strips`` (exact strip tests), ``growth`` (Algorithm 1) and ``build`` (build_tunnels). Every
name stays importable from ``planners.tunnels``.

Units: metres, radians, seconds.
"""

from .build import build_tunnels
from .config import CORNER_LABELS, FORMS, TunnelConfig, TunnelSet
from .growth import algorithm1_reference, grow_boxes
from .references import disc_references, finite_difference_heading, node_times

__all__ = [
    "TunnelConfig",
    "TunnelSet",
    "FORMS",
    "CORNER_LABELS",
    "node_times",
    "disc_references",
    "finite_difference_heading",
    "grow_boxes",
    "build_tunnels",
    "algorithm1_reference",
]
