"""A plan laid on the env's control grid: :class:`Reference` (states, feed-forward controls,
LQR gains) and the trajectory surgery the rungs do on plans (:func:`executable_reference`,
:func:`splice`, :func:`time_scaled`, :func:`join`, :func:`held`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from planners.datatypes import Trajectory, Tunnel
from planners.vehicle import VehicleParams

from .config import REFERENCE_VARIANTS
from .lqr import linearise, lqr_gains

if TYPE_CHECKING:
    from .config import ExpertConfig

__all__ = ["Reference", "executable_reference", "splice", "time_scaled", "join", "held"]


@dataclass(frozen=True, eq=False)
class Reference:
    """A plan laid on the env's control grid: what the tracker follows.

    ``trajectory``: the verified plan (its own clock, from 0); ``t0``: the env time (s) at which
    the plan's clock reads 0; ``dt``: control period (s); ``states`` (M+1, 5): the reference at
    ``t0 + j dt`` (:func:`executable_reference` of ``variant``; the goal state after t_f,
    heading unwrapped); ``controls`` (M, 2): the feed-forward [a, omega] from step j to j+1
    (0 after t_f); ``gains`` (M, 2, 5) LQR gains or None; ``tunnels`` drawn as an overlay;
    ``source``: which call made it ("plan", "plan (dense)", a rung name); ``cost_to_go``
    (M+1, 5, 5): the LQR's Riccati matrices (None without LQR), so that a reference that ends
    in this one can reuse its tail (:meth:`from_states` with ``tail``).
    """

    trajectory: Trajectory
    t0: float
    dt: float
    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray | None
    tunnels: tuple[Tunnel, ...]
    source: str
    variant: str = "smooth"
    cost_to_go: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])

    def index(self, t: float) -> int:
        """The control-grid step of env time ``t`` (clipped to the reference)."""
        j = int(round((t - self.t0) / self.dt))
        return min(max(j, 0), self.n_steps - 1)

    @classmethod
    def build(
        cls,
        traj: Trajectory,
        t0: float,
        dt: float,
        vehicle: VehicleParams,
        config: ExpertConfig,
        tunnels: Sequence[Tunnel] = (),
        source: str = "plan",
        variant: str = "smooth",
    ) -> Reference:
        """Lay ``traj`` on the grid ``t0 + j dt`` (:func:`executable_reference`), with the
        feed-forward controls between consecutive reference states and, for LQR, the gains."""
        dt_last = float(traj.t[-1] - traj.t[-2])
        t_end = traj.duration + 0.5 * dt_last  # theta, v, phi settle half an element after t_f
        m = int(math.ceil(t_end / dt - 1e-9)) + max(1, int(math.ceil(config.hold / dt)))
        tau = np.arange(m + 1) * dt
        states = executable_reference(traj, tau, variant)
        return cls.from_states(traj, t0, dt, states, vehicle, config, tunnels, source, variant)

    @classmethod
    def from_states(
        cls,
        traj: Trajectory,
        t0: float,
        dt: float,
        states: np.ndarray,
        vehicle: VehicleParams,
        config: ExpertConfig,
        tunnels: Sequence[Tunnel] = (),
        source: str = "plan",
        variant: str = "smooth",
        tail: tuple[Reference, int] | None = None,
    ) -> Reference:
        """A reference of given ``states`` (M+1, 5) at ``t0 + j dt`` (``traj``: what it draws
        and what later re-solves start from), with the feed-forward and, for LQR, the gains.

        ``tail = (ref, j)``: the reference goes on as ``ref`` from its step ``j`` (on the same
        grid): ``states`` is then only the head, its last state ``ref.states[j]``; the tail's
        states, controls, gains and cost-to-go are ``ref``'s own, and the head's gains come from
        the Riccati recursion started at ``ref``'s cost-to-go at step ``j`` (the same gains a
        recursion over the whole reference gives)."""
        states = np.asarray(states, float)
        # feed-forward: the controls that take v and phi from one reference step to the next
        controls = np.diff(states[:, 3:5], axis=0) / dt
        controls[:, 0] = np.clip(controls[:, 0], -vehicle.a_max, vehicle.a_max)
        controls[:, 1] = np.clip(controls[:, 1], -vehicle.omega_max, vehicle.omega_max)
        gains = costs = None
        lqr = config.feedback == "lqr"
        if lqr:
            Q = np.diag(
                [
                    config.q_position,
                    config.q_position,
                    config.q_heading,
                    config.q_speed,
                    config.q_steer,
                ]
            )
            R = np.diag(
                [config.r_accel / vehicle.a_max**2, config.r_steer_rate / vehicle.omega_max**2]
            )
        if tail is not None:
            old, j = tail
            if old.cost_to_go is None and lqr:
                raise ValueError("from_states: the tail reference has no cost-to-go")
            head_states = states
            states = np.concatenate([head_states[:-1], old.states[j:]])
            controls = np.concatenate([controls, old.controls[j:]])
            if lqr:
                A, B = linearise(head_states[:-1], controls[: len(head_states) - 1], dt,
                                 vehicle.wheelbase)  # fmt: skip
                g, c = lqr_gains(A, B, Q, R, old.cost_to_go[j], return_cost=True)
                gains = np.concatenate([g, old.gains[j:]])
                costs = np.concatenate([c[:-1], old.cost_to_go[j:]])
        elif lqr:
            A, B = linearise(states[:-1], controls, dt, vehicle.wheelbase)
            gains, costs = lqr_gains(A, B, Q, R, config.terminal_factor * Q, return_cost=True)
        return cls(
            traj, float(t0), float(dt), states, controls, gains, tuple(tunnels), source, variant,
            costs,
        )  # fmt: skip


def executable_reference(
    traj: Trajectory, times: np.ndarray, variant: str = "smooth", substeps: int = 8
) -> np.ndarray:
    """States [x, y, theta, v, phi] (len(times), 5) of a smooth car that drives the Euler plan.

    On element k an explicit-Euler plan moves on the chord from node k to node k+1 with the
    element's heading theta_k, speed v_k and steering phi_k held; a real car cannot (its v,
    theta and phi are continuous), and reading all five at the nodes is inconsistent by half
    an element (v leads the positions by ``a dt / 2``, 0.25 m of position after 3 s of
    acceleration at t_f / N_fe = 0.17 s; the heading leads the path's tangent by half an
    element's turn). The car that follows the plan's polyline smoothly has instead

    * v (signed): the element speeds at the element midpoints, linear in between;
    * x, y: the polyline at the distance ``D(t) = int_0^t |v|`` travelled (scaled so that it
      ends at the polyline's length; at the nodes ``D(t_k)`` differs from the polyline's
      length to node k by ``O(a dt^2)``);
    * theta: the chord headings at the chord midpoints (the tangent of an arc at the middle of
      its chord), linear in distance, the plan's end headings at its ends;
    * phi: at node k+1 the steering phi_k that made the plan's turn there (one element
      late; as rate-limited as the plan's own profile), linear in time in between, the goal's
      phi one element after t_f. (The exact chord-to-chord steering of the smooth path,
      ``atan(L_W dtheta / distance between chord midpoints)``, changes faster than Omega_max
      near gear changes; tracking it saturates the steering rate.)

    ``variant="nodes"`` keeps the plan's poses instead: x, y and theta linear in time between
    the nodes (the poses the planner verified), v and phi at the element midpoints as above
    (v consistent with the positions; theta then leads the path's tangent by half an
    element's turn: about 0.07 rad at 3 m/s and full lock with 0.17 s elements, which turns the
    front corners 0.25 m away from where the smooth car has them).

    Units: m, rad, m/s, s.
    """
    if variant not in REFERENCE_VARIANTS:
        raise ValueError(f"variant must be one of {REFERENCE_VARIANTS}, got {variant!r}")
    times = np.asarray(times, float)
    t = traj.t
    st = traj.states
    n = len(t) - 1
    th = np.unwrap(st[:, 2])
    dt = np.diff(t)
    mid = t[:-1] + 0.5 * dt
    # speed: v_k at the element midpoints
    v_t = np.concatenate([[t[0]], mid, [t[-1] + 0.5 * dt[-1]]])
    v_v = np.concatenate([st[:1, 3], st[:-1, 3], st[-1:, 3]])
    v_ref = np.interp(times, v_t, v_v)
    if variant == "nodes":
        out = np.empty((len(times), 5))
        for i, col in enumerate((st[:, 0], st[:, 1], th)):
            out[:, i] = np.interp(times, t, col)
        out[:, 3] = v_ref
        out[:, 4] = np.interp(times, v_t, np.concatenate([st[:1, 4], st[:-1, 4], st[-1:, 4]]))
        return out
    fine = np.union1d(np.linspace(t[0], v_t[-1], substeps * (n + 1)), v_t)
    speed = np.abs(np.interp(fine, v_t, v_v))
    d_fine = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))])
    chord = np.hypot(np.diff(st[:, 0]), np.diff(st[:, 1]))
    c = np.concatenate([[0.0], np.cumsum(chord)])
    if d_fine[-1] > 0:
        d_fine *= c[-1] / d_fine[-1]
    d = np.interp(times, fine, d_fine)
    out = np.empty((len(times), 5))
    out[:, 0] = np.interp(d, c, st[:, 0])
    out[:, 1] = np.interp(d, c, st[:, 1])
    # heading: chord headings at chord midpoints (the Euler element's theta is its chord's)
    c_mid = 0.5 * (c[1:] + c[:-1])
    th_d = np.concatenate([[0.0], c_mid, [c[-1]]])
    th_v = np.concatenate([th[:1], th[:-1], th[-1:]])
    out[:, 2] = np.interp(d, th_d, th_v)
    out[:, 3] = v_ref
    # steering: the Euler phi_k of the chord before node k+1 (the steering that made the turn
    # at that node), reached at the node: phi one element late, as rate-limited as the plan's
    p_t = np.concatenate([t, [t[-1] + dt[-1]]])
    knots = np.concatenate([st[:1, 4], st[:-1, 4], st[-1:, 4]])
    out[:, 4] = np.interp(times, p_t, knots)
    return out


def splice(
    traj: Trajectory,
    state: np.ndarray,
    tau: float,
    until: float | None = None,
    lead: float = 0.3,
    control: np.ndarray | None = None,
) -> Trajectory:
    """An initial guess: ``state`` now, then ``traj`` from plan time ``tau + lead`` on.

    The result's clock starts at 0 at ``state`` and runs as ``traj``'s minus ``tau``; it ends
    at plan time ``until`` (interpolated; default t_f). ``lead`` (s) leaves the guess time to
    get from ``state`` back to the plan. ``control`` [a, omega] is the guess's first control.
    """
    tf = traj.duration
    until = tf if until is None else min(float(until), tf)
    t_first = min(tau + lead, until)
    inner = (traj.t > t_first + 1e-6) & (traj.t < until - 1e-6)
    end_s, end_u = traj.sample([until])
    first = np.zeros(2) if control is None else np.asarray(control, float)
    t = np.concatenate([[tau], traj.t[inner], [until]]) - tau
    if t[-1] - t[0] < 1e-3:  # nothing left of the plan: a short hop to its end
        t = np.array([0.0, max(t[-1], 0.1)])
        return Trajectory(t, np.stack([state, end_s[0]]), np.stack([first, end_u[0]]))
    states = np.concatenate([np.asarray(state, float)[None], traj.states[inner], end_s])
    controls = np.concatenate([first[None], traj.controls[inner], end_u])
    return Trajectory(t, states, controls)


def time_scaled(traj: Trajectory, tau: float, kappa: float) -> tuple[Trajectory, float]:
    """The part of ``traj`` from its last node at or before plan time ``tau`` on, driven
    ``kappa`` times as fast (0 < kappa): times divided by kappa (from 0), v times kappa, a times
    kappa^2, omega times kappa; x, y, theta and phi (the path and its steering) unchanged, so an
    explicit-Euler plan stays one. Returns (the piece, the plan time of its first node)."""
    if not kappa > 0.0:
        raise ValueError(f"kappa must be positive, got {kappa!r}")
    k0 = max(0, int(np.searchsorted(traj.t, tau, side="right")) - 1)
    k0 = min(k0, len(traj.t) - 2)
    t = (traj.t[k0:] - traj.t[k0]) / kappa
    states = traj.states[k0:].copy()
    states[:, 3] *= kappa
    controls = traj.controls[k0:].copy()
    controls[:, 0] *= kappa**2
    controls[:, 1] *= kappa
    return Trajectory(t, states, controls), float(traj.t[k0])


def join(first: Trajectory, rest: Trajectory, tau: float) -> Trajectory:
    """``first`` followed by ``rest`` after its plan time ``tau`` (``first`` ends at rest(tau))."""
    keep = rest.t > tau + 1e-6
    if not np.any(keep):
        return first
    t = np.concatenate([first.t, rest.t[keep] - tau + first.t[-1]])
    states = np.concatenate([first.states, rest.states[keep]])
    k0 = int(np.argmax(keep))  # the element of rest that holds tau
    ctrl_join = rest.controls[max(k0 - 1, 0)]
    controls = np.concatenate([first.controls[:-1], ctrl_join[None], rest.controls[keep]])
    ok = np.concatenate([[True], np.diff(t) > 1e-9])
    return Trajectory(t[ok], states[ok], controls[ok])


def held(traj: Trajectory, at: float, pad: float) -> Trajectory:
    """``traj`` with its state at time ``at`` (a node, the car at rest) held ``pad`` s longer."""
    if pad <= 1e-9:
        return traj
    k = int(np.searchsorted(traj.t, at - 1e-9))
    t = np.concatenate([traj.t[: k + 1], [traj.t[k] + pad], traj.t[k + 1 :] + pad])
    states = np.concatenate([traj.states[: k + 1], traj.states[k : k + 1], traj.states[k + 1 :]])
    controls = np.concatenate([traj.controls[:k], [[0.0, 0.0]], traj.controls[k:]])
    return Trajectory(t, states, controls)
