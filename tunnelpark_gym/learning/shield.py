"""A braking safety filter for learned policies, from the observation alone.

:class:`LidarShield` turns the lidar part of an observation back into obstacle points around
the car, predicts where the car goes if it takes the policy's action for one control period
and then brakes to a stop at full deceleration, and replaces the action by braking when the
car rectangle (grown by ``margin``) would touch a point on the way. It reads nothing the
policy does not see: no map, no true state. It is the emergency brake of a deployed car, not
a planner: a blocked car stands still, so what was a collision becomes a stop, and a stop the
policy does not drive out of becomes a time-out. It is no guarantee either: 64 rays are
sparse near the body, and a corner between two rays is seen late (:class:`ShieldMemory`
keeps the points of the last few frames, which catches most of them). Measured figures:
``docs/results.md``.

* ``spec + "+shield"`` in :func:`tunnelpark_gym.learning.policy.load_policy` (for example
  ``experiments.evaluate --policy generalist generalist+shield``) is :class:`ShieldedPolicy`
  around the policy ``spec`` names;
* :class:`ShieldedModel` wraps anything with SB3's ``predict(obs, deterministic)`` (a model
  or its policy, batched observations; it clears a car's memory on SB3's ``episode_start``),
  for :func:`tunnelpark_gym.learning.evaluation.evaluate_batched`;
* :class:`ShieldRun` is one caller's cars behind the shield (their memory and, with a
  :class:`StallRecovery`, the actions drawn from the policy's own distribution when a car
  stands still): the step both :class:`ShieldedModel` and the checkpoint form
  (:mod:`tunnelpark_gym.learning.shielded_policy`, ``generalist_shield.zip``) use.

Geometry: ray ``k`` leaves the body's centre at body-frame angle ``lidar.angles[k]``; its
reading ``c`` in [0, 1] is the clearance from the body's edge over ``lidar.range``, so the
hit lies ``edge(angle) + c * range`` from the centre (``c = 1``: no hit). Between two
neighbouring hits less than ``join`` metres apart in range, ``fill`` more points are put on
the segment joining them, so that a flat side between two rays is not a gap. The motion
model is the env's (eq. 1: a = a_max u0, omega = Omega_max u1, v and phi saturating), Euler
integrated in ``substeps`` steps per period (16 for carrying remembered points: 1 mm from
the env's exact step). :meth:`LidarShield.unsafe` runs as one compiled loop over the cars
where numba is installed (the ``[fast]`` extra; it skips points out of the car's reach), the
vectorised numpy code otherwise; both give the same answers (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planners.validation import check_int, check_number
from planners.vehicle import VehicleParams
from tunnelpark_gym.vector.kernels import HAVE_NUMBA

from .policy import Policy

__all__ = [
    "LidarShield",
    "ShieldMemory",
    "StallRecovery",
    "ShieldRun",
    "ShieldedPolicy",
    "ShieldedModel",
]

_N_STATE = 6  # observation entries before the lidar (see TunnelParkEnv)


def _unsafe_cars(px, py, ok, v0, phi0, u0, u1, prm):
    """Per car: does its motion under (u0, u1) for one period, then braking, bring the grown
    rectangle onto one of its points? The loop form of :meth:`LidarShield.unsafe` (the same
    arithmetic, step for step), compiled with numba where it is installed. ``prm``: centre
    offset, half length + margin, half width + margin, dt, substeps, horizon, a_max, v_max,
    omega_max, phi_max, wheelbase."""
    off, hl, hw, dt = prm[0], prm[1], prm[2], prm[3]
    k, horizon = int(prm[4]), int(prm[5])
    a_max, v_max, om, phi_max, wb = prm[6], prm[7], prm[8], prm[9], prm[10]
    reach2 = hl * hl + hw * hw + 1e-6  # a point farther from the centre cannot be inside
    n, p = px.shape
    out = np.zeros(n, dtype=np.bool_)
    h = dt / k
    for i in range(n):
        x, y, th, v, phi = -off, 0.0, 0.0, v0[i], phi0[i]
        a = u0[i]
        for step in range(horizon):
            if step > 0:  # braking toward a stop, as fast as allowed without overshooting
                a = min(max(-v / (a_max * dt), -1.0), 1.0)
            for _ in range(k):
                v = min(max(v + a_max * a * h, -v_max), v_max)
                phi = min(max(phi + om * u1[i] * h, -phi_max), phi_max)
                x = x + v * math.cos(th) * h
                y = y + v * math.sin(th) * h
                th = th + v * math.tan(phi) / wb * h
            c, s = math.cos(th), math.sin(th)
            cx, cy = x + off * c, y + off * s
            for j in range(p):
                if not ok[i, j]:
                    continue
                dx, dy = px[i, j] - cx, py[i, j] - cy
                if dx * dx + dy * dy > reach2:
                    continue
                if abs(c * dx + s * dy) < hl and abs(-s * dx + c * dy) < hw:
                    out[i] = True
                    break
            if out[i]:
                break
    return out


_unsafe_jit = None
if HAVE_NUMBA:
    try:
        from tunnelpark_gym.vector.kernels import _numba

        _unsafe_jit = _numba.njit(cache=True)(_unsafe_cars)
        _z, _p = np.zeros(1), np.zeros((1, 1))  # compile now: a failure keeps the numpy code
        _unsafe_jit(_p, _p, _p > 0, _z, _z, _z, _z, np.ones(11))
    except Exception:  # noqa: BLE001  (no C toolchain, an unsupported numpy, ...)
        _unsafe_jit = None


class LidarShield:
    """Brake when the policy's action, followed by a full stop, would touch a lidar point.

    ``vehicle``, ``lidar`` and ``dt`` must be those of the env the observations come from
    (:meth:`from_env` reads them). ``margin`` (m) grows the car rectangle in the test.
    """

    def __init__(self, vehicle: VehicleParams | None = None, lidar=None, dt: float = 0.1,
                 margin: float = 0.05, join: float = 0.6, fill: int = 3, substeps: int = 2):  # fmt: skip
        from tunnelpark_gym.world import LidarSpec

        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        self.lidar = lidar if lidar is not None else LidarSpec()
        if self.lidar.n_rays == 0:
            raise ValueError("LidarShield needs a lidar: the env's LidarSpec has n_rays = 0")
        self.dt = check_number("LidarShield", "dt", dt, lo=0, lo_open=True)
        self.margin = check_number("LidarShield", "margin", margin, lo=0.0, hi=1.0)
        self.join = check_number("LidarShield", "join", join, lo=0.0)
        self.fill = check_int("LidarShield", "fill", fill, lo=0)
        self.substeps = check_int("LidarShield", "substeps", substeps, lo=1)
        self.compiled = True  # the numba loop where it is installed (False: the numpy code)
        veh = self.vehicle
        self._hl, self._hw = veh.length / 2.0, veh.width / 2.0
        self._angles = self.lidar.angles
        c, s = np.abs(np.cos(self._angles)), np.abs(np.sin(self._angles))
        with np.errstate(divide="ignore"):
            self._edge = np.minimum(self._hl / c, self._hw / s)
        # braking from top speed takes ceil(v_max / (a_max dt)) periods; one more for the action
        self.horizon = 1 + math.ceil(veh.v_max / (veh.a_max * self.dt) - 1e-9)
        # the compiled loop's constants (see _unsafe_cars)
        self._prm = np.array([veh.centre_offset, self._hl + self.margin, self._hw + self.margin,
                              self.dt, self.substeps, self.horizon, veh.a_max, veh.v_max,
                              veh.omega_max, veh.phi_max, veh.wheelbase])  # fmt: skip

    @classmethod
    def from_env(cls, env, **kwargs) -> LidarShield:
        """The shield for ``env`` (a TunnelPark env, wrapped or not, or the batched env)."""
        base = getattr(env, "unwrapped", env)
        lidar = getattr(base, "lidar_spec", None)
        if lidar is None:
            lidar = base._template.lidar_spec  # the batched env keeps it on its template
        return cls(base.vehicle, lidar, base.dt, **kwargs)

    # ------------------------------------------------------------------ geometry
    def points(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Obstacle points ``(x, y, valid)``, each ``(N, P)``, in the frame of the body's
        centre (x along the heading), from a batch of observations."""
        lid = obs[:, _N_STATE:].astype(np.float64)
        r = self._edge[None, :] + lid * self.lidar.range
        hit = lid < 1.0 - 1e-6
        a = self._angles
        x, y = r * np.cos(a), r * np.sin(a)
        xs, ys, ok = [x], [y], [hit]
        if self.fill:
            nxt = np.roll(np.arange(r.shape[1]), -1)
            pair = hit & hit[:, nxt] & (np.abs(r - r[:, nxt]) < self.join)
            if not self.lidar.full_circle:
                pair[:, -1] = False
            for j in range(1, self.fill + 1):
                t = j / (self.fill + 1)
                xs.append(x + t * (x[:, nxt] - x))
                ys.append(y + t * (y[:, nxt] - y))
                ok.append(pair)
        return np.concatenate(xs, 1), np.concatenate(ys, 1), np.concatenate(ok, 1)

    def _touches(self, px, py, ok, state) -> np.ndarray:
        x, y, th = state[0], state[1], state[2]
        off = self.vehicle.centre_offset
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        dx = px - (x + off * np.cos(th))[:, None]
        dy = py - (y + off * np.sin(th))[:, None]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        m = self.margin
        return ((np.abs(lx) < self._hl + m) & (np.abs(ly) < self._hw + m) & ok).any(axis=1)

    def _step(self, state, u0, u1, substeps: int | None = None):
        veh = self.vehicle
        x, y, th, v, phi = state
        k = substeps or self.substeps
        h = self.dt / k
        for _ in range(k):
            v = np.clip(v + veh.a_max * u0 * h, -veh.v_max, veh.v_max)
            phi = np.clip(phi + veh.omega_max * u1 * h, -veh.phi_max, veh.phi_max)
            x = x + v * np.cos(th) * h
            y = y + v * np.sin(th) * h
            th = th + v * np.tan(phi) / veh.wheelbase * h
        return x, y, th, v, phi

    def _start(self, obs: np.ndarray):
        """Each car's state [x, y, theta, v, phi] in its body-centre frame (P sits
        ``centre_offset`` behind the centre), v and phi from the observation."""
        veh, n = self.vehicle, obs.shape[0]
        return (np.full(n, -veh.centre_offset), np.zeros(n), np.zeros(n),
                obs[:, 0].astype(np.float64) * veh.v_max,
                obs[:, 1].astype(np.float64) * veh.phi_max)  # fmt: skip

    def _braking(self, v: np.ndarray) -> np.ndarray:
        """u0 that brings speed ``v`` toward 0 as fast as allowed, without overshooting."""
        return np.clip(-v / (self.vehicle.a_max * self.dt), -1.0, 1.0)

    def unsafe(self, obs: np.ndarray, actions: np.ndarray, points=None) -> np.ndarray:
        """Per car: would ``actions`` for one period, then braking to a stop, touch a point
        (of ``points``, by default those of ``obs``)?"""
        px, py, ok = self.points(obs) if points is None else points
        if self.compiled and _unsafe_jit is not None:
            _, _, _, v0, phi0 = self._start(obs)
            a = np.asarray(actions, dtype=np.float64)
            return _unsafe_jit(np.ascontiguousarray(px), np.ascontiguousarray(py),
                               np.ascontiguousarray(ok), v0, phi0,
                               np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1]),
                               self._prm)  # fmt: skip
        state = self._step(self._start(obs), actions[:, 0], actions[:, 1])
        bad = self._touches(px, py, ok, state)
        for _ in range(self.horizon - 1):
            state = self._step(state, self._braking(state[3]), actions[:, 1])
            bad |= self._touches(px, py, ok, state)
        return bad

    def motion(self, obs: np.ndarray, actions: np.ndarray):
        """Where the body's centre frame moves in one period: ``(dx, dy, dtheta)`` per car, in
        the frame it leaves (the env's motion model, from the observed v and phi)."""
        off = self.vehicle.centre_offset
        x, y, th, _, _ = self._step(self._start(obs), actions[:, 0], actions[:, 1], substeps=16)
        return x + off * np.cos(th), y + off * np.sin(th), th

    # ------------------------------------------------------------------ the filter
    def filter(self, obs, actions, memory: ShieldMemory | None = None):
        """``(actions, braked)`` for a batch ``(N, 6 + n_rays)`` of observations (or one
        observation) and the policy's actions for them: the unsafe ones replaced by braking
        (the steering rate is kept). With ``memory``, the points of its last frames count as
        well, and this step's are added to it."""
        obs = np.asarray(obs, dtype=np.float64)
        act = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        single = obs.ndim == 1
        obs, act = np.atleast_2d(obs), act.reshape(-1, 2)
        want = _N_STATE + self.lidar.n_rays
        if obs.shape[1] != want or act.shape[0] != obs.shape[0]:
            raise ValueError(
                f"LidarShield: observations must be (N, {want}) with actions (N, 2) for a "
                f"{self.lidar.n_rays}-ray lidar, got {obs.shape} and {np.shape(actions)}"
            )
        pts = self.points(obs)
        if memory is not None:
            pts = memory.recall(pts)
        bad = self.unsafe(obs, act, pts)
        if bad.any():
            v = obs[:, 0] * self.vehicle.v_max
            act[bad, 0] = self._braking(v[bad])
        if memory is not None:
            memory.moved(self.motion(obs, act))
        out = act.astype(np.float32)
        return (out[0], bad[:1]) if single else (out, bad)


class ShieldMemory:
    """The obstacle points of each car's last ``frames`` observations, carried into its
    current frame by the motion of the actions taken (obstacles do not move). Sparse rays
    sweep over a corner as the car moves; remembered, the corner is not lost between them."""

    def __init__(self, frames: int = 5):
        self.frames = check_int("ShieldMemory", "frames", frames, lo=1)
        self._pts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_motion = None  # the motion of the last moved()

    def clear(self, mask: np.ndarray | None = None) -> None:
        """Forget everything, or the cars of ``mask`` (new episodes)."""
        if mask is None or self._pts is None:
            self._pts = None
        else:
            self._pts[2][np.asarray(mask, bool)] = False

    def recall(self, pts):
        """``pts`` with the remembered points of the same cars joined on; stores them all."""
        px, py, ok = pts
        n, p = px.shape
        if self._pts is not None and self._pts[0].shape[0] == n:
            mx, my, mok = self._pts
            keep = min(mx.shape[1], p * (self.frames - 1))
            px = np.concatenate([px, mx[:, :keep]], 1)
            py = np.concatenate([py, my[:, :keep]], 1)
            ok = np.concatenate([ok, mok[:, :keep]], 1)
        self._pts = (px, py, ok)
        return px, py, ok

    def moved(self, motion) -> None:
        """Carry the stored points into the frame the cars move to (``LidarShield.motion``)."""
        self.last_motion = motion
        dx, dy, dth = (m[:, None] for m in motion)
        px, py, ok = self._pts
        qx, qy = px - dx, py - dy
        c, s = np.cos(dth), np.sin(dth)
        self._pts = (c * qx + s * qy, -s * qx + c * qy, ok)


@dataclass(frozen=True)
class StallRecovery:
    """Sampled actions for a car that stands still: when a car has moved less than ``still``
    (metres of travel plus half its turning in radians) over its last ``window`` steps, its
    next ``moves`` actions are drawn from the policy's own Gaussian, its std widened ``scale``
    times (mean and std at each observation), instead of taking its mean, and still go through
    the shield. A deterministic policy the shield holds at a bay's mouth sees the same
    observation and asks for the same blocked action for ever; a draw around its own mean lets
    it try another. The draws of an episode come from a generator seeded by ``seed`` and the
    episode's first observation (rounded), so a scene gets the same draws wherever it runs.
    The defaults were chosen on validation seeds (``docs/notes/generalist.md``)."""

    window: int = 20
    moves: int = 20
    still: float = 0.2
    scale: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_int("StallRecovery", "window", self.window, lo=1)
        check_int("StallRecovery", "moves", self.moves, lo=1)
        check_number("StallRecovery", "still", self.still, lo=0.0)
        check_number("StallRecovery", "scale", self.scale, lo=0.0, lo_open=True)
        check_int("StallRecovery", "seed", self.seed, lo=0)


def _scene_keys(obs: np.ndarray) -> np.ndarray:
    """A 32-bit number per row of ``obs`` (episodes' first observations) that 1e-4 of float
    noise does not change."""
    q = np.round(np.asarray(obs, np.float64) * 1e3).astype(np.int64)
    w = np.arange(q.shape[1], dtype=np.int64) * 2654435761 + 1
    return np.bitwise_xor.reduce(q * w, axis=1) & 0xFFFFFFFF


class ShieldRun:
    """One caller's batch of cars behind a shield: each car's remembered points
    (:class:`ShieldMemory`, ``memory`` frames; 0 for none) and, with a :class:`StallRecovery`,
    how far it moved lately and how many sampled actions it has left. It is the SB3 ``state``
    that :class:`~tunnelpark_gym.learning.shielded_policy.ShieldedActorCriticPolicy` hands back;
    ``braked``, ``actions`` and ``recoveries`` count what happened so far."""

    def __init__(self, memory: int = 5, recovery: StallRecovery | None = None):
        self.memory = ShieldMemory(memory) if memory else None
        self.recovery = recovery
        self.braked = self.actions = self.recoveries = 0
        self._n: int | None = None

    def _resize(self, n: int) -> None:
        w = self.recovery.window if self.recovery is not None else 1
        self._moved = np.full((n, w), np.inf)  # inf until a whole window has been driven
        self._left = np.zeros(n, dtype=np.int64)
        self._key = np.full(n, -1, dtype=np.int64)  # the episode's scene key (-1: not yet)
        self._rngs: list[np.random.Generator | None] = [None] * n  # made at a car's first draw
        self._n = n
        if self.memory is not None:
            self.memory.clear()

    def step(self, shield: LidarShield, obs, actions, episode_start=None, moments=None):
        """``(actions, braked)`` for one step of the batch ``obs`` (N, 6 + n_rays): the cars of
        ``episode_start`` begin new episodes; with a recovery, ``moments(idx)`` gives the
        policy's ``(mean, std)``, each (len(idx), 2), for the cars that draw this step."""
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        act = np.array(np.asarray(actions, dtype=np.float64).reshape(-1, 2))
        n = obs.shape[0]
        if self._n != n:
            self._resize(n)
        if episode_start is not None:
            new = np.asarray(episode_start, dtype=bool).reshape(-1)
            if self.memory is not None:
                self.memory.clear(new)
            self._moved[new], self._left[new], self._key[new] = np.inf, 0, -1
            for i in np.flatnonzero(new):
                self._rngs[i] = None
        rec = self.recovery
        drawing = np.zeros(n, dtype=bool)
        if rec is not None and moments is not None:
            fresh = self._key < 0
            if fresh.any():  # the episode's first observation names its scene
                self._key[fresh] = _scene_keys(obs[fresh])
            stalled = (self._left == 0) & (self._moved.sum(axis=1) < rec.still)
            self._left[stalled] = rec.moves
            self.recoveries += int(stalled.sum())
            drawing = self._left > 0
            if drawing.any():
                idx = np.flatnonzero(drawing)
                mean, std = moments(idx)
                for i in idx:
                    if self._rngs[i] is None:
                        self._rngs[i] = np.random.default_rng([rec.seed, int(self._key[i])])
                noise = np.stack([self._rngs[i].standard_normal(2) for i in idx])
                act[idx] = np.asarray(mean) + rec.scale * np.asarray(std) * noise
                self._left[idx] -= 1
        out, bad = shield.filter(obs, act, self.memory)
        if rec is not None:
            if self.memory is not None:  # the motion filter() just carried the memory by
                dx, dy, dth = self.memory.last_motion
            else:
                dx, dy, dth = shield.motion(obs, out.astype(np.float64))
            self._moved = np.roll(self._moved, -1, axis=1)
            self._moved[:, -1] = np.hypot(dx, dy) + 0.5 * np.abs(dth)
        self.braked += int(bad.sum())
        self.actions += int(bad.size)
        return out, bad


class ShieldedModel:
    """``predict(obs, deterministic)`` of ``model`` (an SB3 model or policy) with
    :class:`LidarShield` on its actions, for batched evaluation; ``recovery`` (a
    :class:`StallRecovery`) draws from the model's policy when a car stands still."""

    def __init__(self, model, shield: LidarShield, memory: int = 5,
                 recovery: StallRecovery | None = None):  # fmt: skip
        self.model, self.shield = model, shield
        self.run = ShieldRun(memory, recovery)
        self.observation_space = getattr(model, "observation_space", None)

    @property
    def braked(self) -> int:
        """Actions replaced so far."""
        return self.run.braked

    @property
    def actions(self) -> int:
        return self.run.actions

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        act, state = self.model.predict(obs, state, episode_start, deterministic)
        moments = None
        if self.run.recovery is not None and deterministic:
            from .shielded_policy import policy_moments

            policy = getattr(self.model, "policy", self.model)
            o = np.atleast_2d(np.asarray(obs))
            moments = lambda idx: policy_moments(policy, o[idx])  # noqa: E731
        act, _ = self.run.step(self.shield, obs, act, episode_start, moments)
        return (act[0] if np.asarray(obs).ndim == 1 else act), state


@dataclass
class ShieldedPolicy(Policy):
    """``inner``'s actions through :class:`LidarShield` (built for each env it is bound to);
    ``braked`` counts the actions it replaced."""

    inner: Policy | None = None
    shield_kwargs: dict[str, Any] = field(default_factory=dict)
    memory: int = 5

    def __post_init__(self) -> None:
        if self.inner is None:
            raise ValueError("ShieldedPolicy needs the policy it filters")
        self.env_id, self.env_kwargs = self.inner.env_id, dict(self.inner.env_kwargs)
        self._shield: LidarShield | None = None
        self._memory: ShieldMemory | None = None
        self.braked = 0

    def bind(self, env) -> None:
        self.inner.bind(env)
        self._shield = LidarShield.from_env(env, **self.shield_kwargs)
        self._memory = ShieldMemory(self.memory) if self.memory else None

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)
        if self._memory is not None:
            self._memory.clear()

    def act(self, obs) -> np.ndarray:
        if self._shield is None:
            raise RuntimeError("ShieldedPolicy.act before bind(env)")
        act, bad = self._shield.filter(obs, self.inner.act(obs), self._memory)
        self.braked += int(bad[0])
        return act

    def step_info(self) -> dict[str, Any]:
        return self.inner.step_info()

    def gave_up(self) -> bool:
        return self.inner.gave_up()

    def dataset_info(self, info):
        return self.inner.dataset_info(info)
