"""The tunnels of one trajectory: :func:`build_tunnels` chooses the form per node (discs or the
exact footprint), grows every box with Algorithm 1 and collects them in a :class:`TunnelSet`."""

from __future__ import annotations

import numpy as np

from ..datatypes import Trajectory, Tunnel
from ..geometry import ObstacleMap, rect_corners
from ..vehicle import VehicleParams
from .config import CORNER_LABELS, FORMS, TunnelConfig, TunnelSet
from .growth import grow_boxes
from .references import disc_references, finite_difference_heading, node_times

__all__ = ["build_tunnels"]


def _corner_offsets(vehicle: VehicleParams) -> np.ndarray:
    x0, x1, y0, y1 = vehicle.body_box()
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def build_tunnels(
    reference: Trajectory,
    omap: ObstacleMap,
    vehicle: VehicleParams,
    config: TunnelConfig | None = None,
    form: str = "mixed",
) -> TunnelSet:
    """Grow the tunnels around ``reference`` (Traj_P, or an optimised trajectory).

    ``form``: "discs" (the paper's, every node), "footprint" (the exact car rectangle, every
    node) or "mixed" (discs where they fit with ``fit_margin`` to spare, footprint elsewhere).
    Whether every box is usable is in ``TunnelSet.ok``; nothing is raised for a bad reference.
    """
    config = TunnelConfig() if config is None else config
    if form not in FORMS:
        raise ValueError(f"tunnel form must be one of {FORMS}, got {form!r}")
    if not isinstance(reference, Trajectory):
        raise ValueError(f"reference must be a Trajectory, got {type(reference).__name__}")
    n_b = config.n_boxes
    n = config.n_discs
    radius = vehicle.disc_radius(n)
    times = node_times(reference, n_b)
    poses = reference.sample(times)[0][:, :3]
    centres = disc_references(reference, vehicle, n, times)  # (n_b, n, 2)
    dist = omap.point_distance(centres)  # (n_b, n)
    fits = np.all(dist >= radius + config.margin, axis=1)
    if form == "discs":
        use_fp = np.zeros(n_b, bool)
    elif form == "footprint":
        use_fp = np.ones(n_b, bool)
    else:
        use_fp = ~np.all(dist >= radius + config.margin + config.fit_margin, axis=1)

    tunnels: list[Tunnel] = []
    frames_all, ext_all, active_rows = [], [], []
    offs = vehicle.disc_offsets(n)
    disc_nodes = np.nonzero(~use_fp)[0]
    fp_nodes = np.nonzero(use_fp)[0]
    with_discs = len(disc_nodes) > 0 or form == "discs"
    # disc boxes: the node is the core, axes along theta_f, clearance R (+ margin)
    fr_d = np.zeros((n, n_b, 3))
    for j in range(n):
        fr_d[j, :, :2] = centres[:, j]
        fr_d[j, :, 2] = finite_difference_heading(centres[:, j], poses[:, 2])
    fr_f = poses.copy()  # footprint boxes: the car is the core, axes along its heading
    body = np.array(vehicle.body_box())
    # ---------------------------------------------- Algorithm 1, every box in one call
    f_rows = [fr_d[:, disc_nodes].reshape(-1, 3), fr_f[fp_nodes]]
    c_rows = [np.zeros((n * len(disc_nodes), 4)), np.tile(body, (len(fp_nodes), 1))]
    cl_rows = [
        np.full(n * len(disc_nodes), radius + config.margin),
        np.full(len(fp_nodes), config.margin),
    ]
    fill_rows = np.concatenate([np.zeros(n * len(disc_nodes), bool), np.full(len(fp_nodes), True)])
    e_all, _, ok_all = grow_boxes(
        omap,
        np.concatenate(f_rows),
        np.concatenate(c_rows),
        np.concatenate(cl_rows),
        config,
        fill=fill_rows & config.fill,
    )
    n_disc_rows = n * len(disc_nodes)
    core_ok = np.ones(n_b, bool)
    core_ok[disc_nodes] &= ok_all[:n_disc_rows].reshape(n, len(disc_nodes)).all(axis=0)
    core_ok[fp_nodes] &= ok_all[n_disc_rows:]
    if with_discs:
        ex = np.zeros((n, n_b, 4))
        ex[:, disc_nodes] = e_all[:n_disc_rows].reshape(n, len(disc_nodes), 4)
        for j in range(n):
            tunnels.append(
                Tunnel(rect_corners(fr_d[j], ex[j]), label=f"disc {j}", offset=(offs[j], 0.0))
            )
            frames_all.append(fr_d[j])
            ext_all.append(ex[j])
            active_rows.append(~use_fp)
    if len(fp_nodes):
        ex = np.tile(body, (n_b, 1))
        ex[fp_nodes] = e_all[n_disc_rows:]
        verts = rect_corners(fr_f, ex)
        for lab, off in zip(CORNER_LABELS, _corner_offsets(vehicle), strict=True):
            tunnels.append(Tunnel(verts, label=lab, offset=tuple(off)))
            frames_all.append(fr_f)
            ext_all.append(ex)
            active_rows.append(use_fp.copy())
    node_form = np.where(use_fp, "footprint", "discs")
    actual = "discs" if not use_fp.any() else ("footprint" if use_fp.all() else "mixed")
    return TunnelSet(
        form=actual,
        tunnels=tuple(tunnels),
        active=np.array(active_rows, bool),
        node_form=node_form,
        times=times,
        poses=poses,
        frames=np.array(frames_all),
        extents=np.array(ext_all),
        fits=fits,
        core_ok=core_ok,
        n_discs=n,
        radius=radius,
        config=config,
    )
