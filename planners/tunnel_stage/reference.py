"""Reference helpers of the optimisation stage: the waits the OCP needs in its reference
(:func:`with_start_dwell`, :func:`with_steering_dwells`) and the steering-aware re-timing of
a solution for the refinement (:func:`steering_aware_retime`)."""

from __future__ import annotations

import math

import numpy as np

from ..datatypes import Trajectory
from ..vehicle import VehicleParams

__all__ = ["with_start_dwell", "with_steering_dwells", "steering_aware_retime"]


def with_start_dwell(traj: Trajectory, n_fe: int) -> Trajectory:
    """Traj_P delayed by one element: the car waits at the start for ``t~_f / (N_fe - 1)``.

    With the car at rest and ``a(0) = 0``, explicit Euler pins the state at node 1 to the
    start (``u_0`` is fixed by eq. (3)), so the optimum cannot move during the first element.
    Delaying the reference by exactly one element of the new horizon makes the boxes and the
    initial guess agree with that: node k of the OCP meets Traj_P's node k - 1.
    """
    if n_fe < 2:
        raise ValueError(f"n_fe must be >= 2, got {n_fe!r}")
    delta = traj.duration / (n_fe - 1)
    t = np.concatenate([[traj.t[0]], traj.t + delta])
    states = np.concatenate([traj.states[:1], traj.states])
    controls = np.concatenate([traj.controls[:1], traj.controls])
    states[0, 3] = 0.0
    controls[0] = 0.0
    return Trajectory(t, states, controls)


def with_steering_dwells(
    traj: Trajectory, phi_start: float, phi_goal: float, vehicle: VehicleParams
) -> Trajectory:
    """Traj_P with the car waiting for its steering wherever it stands still.

    The minimum-time course treats the steering angle as free to jump, but |omega| <= Omega_max:
    at the start (phi(0) is fixed by eq. (3)), at every stop between gears and at the goal, a
    change of phi by dphi takes dphi / Omega_max. This inserts those waits (pose held, v = 0,
    phi ramped at Omega_max), so that the reference's timing — which decides the box of every
    OCP node — leaves the optimum the time it needs. Where nothing changes it returns ``traj``.
    """
    t = np.asarray(traj.t, float)
    st = traj.states
    w = vehicle.omega_max
    n = len(t)
    # stops: the ends and interior samples at rest (the time course stops at every gear change)
    stop = np.nonzero(np.abs(st[:, 3]) < 1e-9)[0]
    inserts = []  # (sample index, phi before, phi after)
    for k in stop:
        if k == 0:
            before, after = phi_start, st[0, 4]
        elif k == n - 1:
            before, after = st[k - 1, 4] if n > 1 else st[k, 4], phi_goal
        else:
            before, after = st[k - 1, 4], st[k, 4]
        if abs(after - before) > 1e-9:
            inserts.append((int(k), float(before), float(after)))
    if not inserts:
        return traj
    ts, ss, us = [], [], []
    shift = 0.0
    last = 0
    for k, before, after in inserts:
        # samples before the stop, shifted
        ts.append(t[last:k] + shift)
        ss.append(st[last:k])
        us.append(traj.controls[last:k])
        dur = abs(after - before) / w
        ramp_t = np.array([t[k] + shift, t[k] + shift + dur])
        pose = np.repeat(st[k : k + 1], 2, axis=0)
        pose[:, 3] = 0.0
        pose[:, 4] = [before, after]
        ctrl = np.array([[0.0, np.sign(after - before) * w], traj.controls[k]])
        ts.append(ramp_t)
        ss.append(pose)
        us.append(ctrl)
        shift += dur
        last = k + 1
    ts.append(t[last:] + shift)
    ss.append(st[last:])
    us.append(traj.controls[last:])
    t_new = np.concatenate(ts)
    s_new = np.concatenate(ss)
    u_new = np.concatenate(us)
    # the final insert ends at the goal with phi_goal; the terminal control is the goal's
    if inserts[-1][0] == n - 1:
        u_new[-1] = traj.controls[-1]
    keep = np.concatenate([[True], np.diff(t_new) > 1e-12])
    return Trajectory(t_new[keep], s_new[keep], u_new[keep])


_AT_REST = 1e-6  # m/s: node speeds below this are taken as 0 by the re-timing


def steering_aware_retime(traj: Trajectory, vehicle: VehicleParams) -> Trajectory:
    """The minimum-time course along ``traj``'s path with the steering rate respected.

    Same samples of (x, y, theta, phi) and the same gears; a new timing: bang-bang in ``a``
    (``|a| <= a_max``, ``|v| <= v_max``, at rest at the ends and at every gear change) with the
    interval from sample k to k+1 crossed in at least ``|phi_{k+1} - phi_k| / Omega_max``.
    Used by the refinement: the OCP's nodes are evenly spaced in time, so the reference's
    timing decides how many nodes each part of the path gets; re-timing the optimised path
    this way gives slow, tightly steered parts more nodes and open parts fewer.
    """
    st = traj.states
    ds = np.hypot(np.diff(st[:, 0]), np.diff(st[:, 1]))
    n = len(ds)
    gear = np.sign(st[:-1, 3] + st[1:, 3])
    for k in range(n - 1, -1, -1):  # an interval at rest takes the gear of the next one
        if gear[k] == 0:
            gear[k] = gear[k + 1] if k + 1 < n else 1.0
    t_steer = np.abs(np.diff(st[:, 4])) / vehicle.omega_max
    with np.errstate(divide="ignore", invalid="ignore"):
        v_int = np.minimum(np.where(t_steer > 0, ds / t_steer, np.inf), vehicle.v_max)
    vn = np.full(n + 1, vehicle.v_max)
    vn[:-1] = np.minimum(vn[:-1], v_int)
    vn[1:] = np.minimum(vn[1:], v_int)
    cusp = np.nonzero(gear[1:] != gear[:-1])[0] + 1
    vn[[0, -1]] = 0.0
    vn[cusp] = 0.0
    a2 = 2.0 * vehicle.a_max
    for k in range(n):  # forward and backward passes: v^2 changes by at most 2 a_max ds
        vn[k + 1] = min(vn[k + 1], math.sqrt(vn[k] ** 2 + a2 * ds[k]))
    for k in range(n - 1, -1, -1):
        vn[k] = min(vn[k], math.sqrt(vn[k + 1] ** 2 + a2 * ds[k]))
    # a node speed of a micrometre per second is a node at rest: an interval of ~0 length with
    # a steering change (an OCP's dwell) leaves such speeds, and the interval next to it would
    # take 2 ds / vsum, hours (parallel seed 7200491's refinement: 30,000 s)
    vn[vn < _AT_REST] = 0.0
    vsum = vn[:-1] + vn[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(vsum > 1e-12, 2.0 * ds / vsum, 2.0 * np.sqrt(ds / vehicle.a_max))
    dt = np.maximum(dt, t_steer)
    keep = np.concatenate([[True], dt > 1e-12])
    t = np.concatenate([[0.0], np.cumsum(dt)])[keep]
    states = st.copy()
    states[:, 3] = vn * np.concatenate([gear[:1], gear])
    states = states[keep]
    dtk = np.diff(t)
    a = np.clip(np.diff(states[:, 3]) / dtk, -vehicle.a_max, vehicle.a_max)
    om = np.clip(np.diff(states[:, 4]) / dtk, -vehicle.omega_max, vehicle.omega_max)
    controls = np.column_stack(
        [np.append(a, traj.controls[-1, 0]), np.append(om, traj.controls[-1, 1])]
    )
    return Trajectory(t, states, controls)
