"""The rollout side of the lean PPO loop: cars driving the batched env, and what they return.

:class:`Rollouts` owns the :class:`~tunnelpark_gym.vector.TunnelParkVectorEnv` of a run and
everything that decides what a training step pays and where an episode begins:

* the shaped reward: the env's reward plus the progress ``Phi(s') - Phi(s)`` of the run's
  :class:`~tunnelpark_gym.learning.curricula.Shaping` potential (with the obstacle-aware axle
  distances of :mod:`~tunnelpark_gym.learning.geodesic` when asked), divided by a running
  standard deviation of the discounted return (:class:`RunningStd`);
* new episodes: the reverse curriculum of starts near the goal
  (:class:`~tunnelpark_gym.learning.curricula._NearStarts`), scene replay
  (:mod:`~tunnelpark_gym.learning.replay`) and the stall cut (a car that stands still too
  long ends its episode like a time limit);
* bootstrapping: a time-limited or cut episode goes on in the value of its last observation;
* the rollout buffers of one update and their GAE(lambda) advantages.

:func:`tunnelpark_gym.learning.ppo.train_lean_ppo` drives it: ``collect`` then ``advantages``
then its own update, once per update.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .curricula import _NearStarts
from .data import train_env_seed
from .replay import _SceneReplay, with_replays

__all__ = ["Rollouts", "RunningStd", "final_rows"]


class RunningStd:
    """Running variance of the discounted return per car (SB3 ``VecNormalize``'s reward
    scaling): rewards are divided by its standard deviation."""

    def __init__(self, n: int, gamma: float):
        self.ret = np.zeros(n)
        self.gamma = gamma
        self.count = 1e-4
        self.mean = 0.0
        self.var = 1.0

    def update(self, reward: np.ndarray, done: np.ndarray) -> None:
        self.ret = self.ret * self.gamma + reward
        b_mean, b_var, b_n = float(self.ret.mean()), float(self.ret.var()), self.ret.size
        delta = b_mean - self.mean
        tot = self.count + b_n
        self.mean += delta * b_n / tot
        m2 = self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / tot
        self.var = m2 / tot
        self.count = tot
        self.ret[done] = 0.0

    @property
    def std(self) -> float:
        return math.sqrt(self.var + 1e-8)


def final_rows(info: dict, key: str, done: np.ndarray, current: np.ndarray) -> np.ndarray:
    """``current`` with the finished sub-envs' entries (rows, for 2-D keys such as ``state``)
    taken from ``info["final_info"]``."""
    out = np.array(current, dtype=np.float64, copy=True)
    if done.any():
        out[done] = np.asarray(info["final_info"][key], dtype=np.float64)[done]
    return out


class Rollouts:
    """``cfg.n_envs`` cars on ``families`` (dealt round-robin), starting at the curriculum's
    first difficulty (or ``difficulty``), seeded from :func:`train_env_seed` (data seeds,
    never evaluation seeds). ``collect(policy, share)`` fills ``cfg.n_steps`` steps per car
    into the buffers ``obs_buf``, ``act_buf``, ``logp_buf``, ``val_buf``, ``rew_buf``,
    ``done_buf``; ``advantages(policy)`` gives GAE advantages and returns for them."""

    def __init__(self, cfg, families, difficulty: float, seed: int, limit: int):
        import torch

        from tunnelpark_gym.vector import TunnelParkVectorEnv

        self.cfg = cfg
        n, T = cfg.n_envs, cfg.n_steps
        self.n = n
        fams = [families[i % len(families)] for i in range(n)]
        cur = cfg.curriculum
        train_d = difficulty if cur.start is None else min(cur.start, difficulty)
        self.env = env = TunnelParkVectorEnv(n, family=fams, difficulty=train_d,
                                             max_episode_steps=limit)  # fmt: skip
        seeds0 = [train_env_seed(seed) + i for i in range(n)]
        self.obs, info = env.reset(seed=seeds0)
        self.shaping = shp = cfg.shaping
        self.wheelbase = env.vehicle.wheelbase
        self.ahead = shp.lateral_ahead(env.scenario_names, self.wheelbase)  # where y is measured
        self.turning = env.vehicle.min_turn_radius
        self.axles = None
        if shp.geodesic:  # obstacle-aware axle distances: fields per scene, rebuilt on resets
            from .geodesic import AxleDistances

            self.axles = AxleDistances(n, self.wheelbase)
            self.axles.refresh(env)
        self.phi = self.potential(info["distance"], info["heading_error"], info["speed"],
                                  info["state"], env.goals_pose, self.ahead)  # fmt: skip
        self.scaler = RunningStd(n, cfg.gamma) if cfg.normalize_reward else None
        uniq = list(dict.fromkeys(families))
        self.near = _NearStarts(cfg.starts, n, seed, groups=[uniq.index(f) for f in fams],
                                labels=uniq)  # fmt: skip
        self.replay = _SceneReplay(cfg.replay, env, seeds0, seed) if cfg.replay.share > 0 else None
        self.shield = self.memory = None
        self.braked = 0  # actions the shield replaced
        if cfg.shield:  # the lidar braking shield as part of the dynamics
            from .shield import LidarShield, ShieldMemory

            self.shield, self.memory = LidarShield.from_env(env), ShieldMemory()
        self.anchor_xy = env.state[:, :2].copy()  # stall cut: where each car was last seen moving
        self.still = np.zeros(n, dtype=np.int64)
        self.cuts = 0
        self.ep_success: list[float] = []
        self.ep_returns: list[float] = []
        self.ep_return = np.zeros(n)
        self.steps = 0
        self.t_env = self.t_net = 0.0
        D = self.obs.shape[1]
        self.obs_buf = torch.zeros((T, n, D))
        self.act_buf = torch.zeros((T, n, 2))
        self.logp_buf = torch.zeros((T, n))
        self.val_buf = torch.zeros((T, n))
        self.rew_buf = np.zeros((T, n))
        self.done_buf = np.zeros((T, n))

    def potential(self, d, h, v, states, goals, at, idx=None):
        """Phi of cars ``idx`` (default all)."""
        shp = self.shaping
        path = shp.path_length(states, goals, self.turning) if shp.reeds_shepp else 0.0
        geo = self.axles.distance(states, idx) if self.axles is not None else 0.0
        return shp.potential(d, h, v, shp.lateral_offset(states, goals, at), path, geo)

    def _ended(self, mask, succ, new_info, obs_now, share):
        """Cars ``mask`` finished their episodes (``succ``) and began new ones (``new_info``):
        the episode statistics, the start curriculum, the new episodes' potentials."""
        env, near, replay = self.env, self.near, self.replay
        own = mask & ~near.near  # episodes on the scenes' own starts
        for i in np.flatnonzero(own & ~replay.replaying if replay else own):
            self.ep_success.append(float(succ[i]))
            self.ep_returns.append(float(self.ep_return[i]))
        self.ep_return[mask] = 0.0
        near.finished(mask, succ)
        if replay is not None:  # failed scenes in, a share of the new episodes on them
            replay.finished(mask, succ, own)
            replay.began(env, mask)
            r_obs, r_info, replayed = replay.restart(env, mask)
            if r_obs is not None:
                obs_now, new_info = with_replays(obs_now, new_info, r_obs, r_info, replayed)
        if self.shaping.lateral_lead:  # the reset cars' new scenes
            self.ahead = self.shaping.lateral_ahead(env.scenario_names, self.wheelbase)
        m = np.flatnonzero(mask)  # only those cars' potentials: the path term is not cheap
        if self.axles is not None:  # their new scenes' fields
            self.axles.refresh(env, m)
        ahead = self.ahead
        self.phi = self.phi.copy()
        self.phi[m] = self.potential(new_info["distance"][m], new_info["heading_error"][m],
                                     new_info["speed"][m], new_info["state"][m],
                                     env.goals_pose[m], ahead[m], m)  # fmt: skip
        new_obs, moved, d0, h0 = near.restart(env, mask, share)
        if new_obs is None:
            return obs_now
        self.phi[moved] = self.potential(d0, h0, np.zeros(moved.size), env.state[moved],
                                         env.goals_pose[moved], ahead[moved], moved)  # fmt: skip
        return new_obs

    def collect(self, policy, share: float) -> None:
        """``cfg.n_steps`` steps of every car with ``policy`` (sampled actions) into the
        buffers; ``share``: this update's share of new episodes that start near the goal."""
        import torch

        cfg, env, n = self.cfg, self.env, self.n
        obs = self.obs
        for t in range(cfg.n_steps):
            ta = time.perf_counter()
            o = torch.as_tensor(obs)
            with torch.no_grad():
                act, val, logp = policy(o)
            tb_ = time.perf_counter()
            a = act.numpy()
            goals = env.goals_pose.copy()  # the finished episodes' goals, before resets
            a_exec = np.clip(a, -1.0, 1.0)
            if self.shield is not None:
                a_exec, braked = self.shield.filter(obs, a_exec, self.memory)
                self.braked += int(braked.sum())
            obs, rew, term, trunc, info = env.step(a_exec)
            tc = time.perf_counter()
            self.t_net += tb_ - ta
            self.t_env += tc - tb_
            done = term | trunc
            d_next = final_rows(info, "distance", done, info["distance"])
            h_next = final_rows(info, "heading_error", done, info["heading_error"])
            v_next = final_rows(info, "speed", done, info["speed"])
            s_next = final_rows(info, "state", done, info["state"])
            phi_next = self.potential(d_next, h_next, v_next, s_next, goals, self.ahead)
            r = rew.astype(np.float64) + self.shaping.scale * (phi_next - self.phi)
            self.phi = phi_next
            self.ep_return += rew
            if done.any():
                succ = np.asarray(info["final_info"]["is_success"], dtype=bool)
                obs = self._ended(done, succ, info, obs, share)
            cut = None
            if cfg.stall_cut:
                obs, cut, v_cut = self._stall_cut(policy, obs, done, share)
                if cut is not None:
                    done = done | cut
            if self.memory is not None:  # cars on a new episode forget the old scene's points
                self.memory.clear(done)
            if self.scaler is not None:
                self.scaler.update(r, done)
                r = r / self.scaler.std
            if cut is not None:  # a cut episode goes on in its value, as a time limit's
                r[np.flatnonzero(cut)] += cfg.gamma * v_cut.squeeze(-1).numpy().astype(np.float64)
            if trunc.any():  # bootstrap the time-limited episodes from their last observation
                idx = np.flatnonzero(trunc & ~term)
                if idx.size:
                    fo = np.stack([info["final_obs"][i] for i in idx])
                    with torch.no_grad():
                        v_fin = policy.predict_values(torch.as_tensor(fo)).squeeze(-1)
                    r[idx] += cfg.gamma * v_fin.numpy().astype(np.float64)
            self.obs_buf[t] = o
            self.act_buf[t] = act
            self.logp_buf[t] = logp
            self.val_buf[t] = val.squeeze(-1)
            self.rew_buf[t] = r
            self.done_buf[t] = done
            self.steps += n
        self.obs = obs

    def _stall_cut(self, policy, obs, done, share):
        """End the episodes of cars that have stood within ``stall_radius`` for ``stall_cut``
        steps: ``(obs, cut mask or None, their values before the cut)``."""
        import torch

        cfg, env = self.cfg, self.env
        xy = env.state[:, :2]
        moving = done | (np.hypot(*(xy - self.anchor_xy).T) > cfg.stall_radius)
        self.anchor_xy[moving] = xy[moving]
        self.still = np.where(moving, 0, self.still + 1)
        if not (self.still >= cfg.stall_cut).any():
            return obs, None, None
        cut = self.still >= cfg.stall_cut
        cut_idx = np.flatnonzero(cut)
        with torch.no_grad():
            v_cut = policy.predict_values(torch.as_tensor(obs[cut_idx]))
        obs, cut_info = env.reset(options={"reset_mask": cut})
        obs = self._ended(cut, np.zeros(self.n, dtype=bool), cut_info, obs, share)
        self.anchor_xy[cut] = env.state[cut, :2]
        self.still[cut] = 0
        self.cuts += cut_idx.size
        return obs, cut, v_cut

    def advantages(self, policy) -> tuple[np.ndarray, np.ndarray]:
        """GAE(lambda) advantages and returns ``(T, n)`` of the buffers, bootstrapped from
        the value of the current observations."""
        import torch

        cfg = self.cfg
        with torch.no_grad():
            last_val = policy.predict_values(torch.as_tensor(self.obs)).squeeze(-1).numpy()
        vals = self.val_buf.numpy()
        T = cfg.n_steps
        adv = np.zeros((T, self.n))
        gae = np.zeros(self.n)
        for t in reversed(range(T)):
            nxt = last_val if t == T - 1 else vals[t + 1]
            nonterm = 1.0 - self.done_buf[t]
            delta = self.rew_buf[t] + cfg.gamma * nxt * nonterm - vals[t]
            gae = delta + cfg.gamma * cfg.gae_lambda * nonterm * gae
            adv[t] = gae
        return adv, adv + vals
