"""Figures in the style of the paper's Figs. 8-13, for any benchmark case.

- Figs. 8-10: the optimised trajectory with the car's footprints;
- Fig. 11: the profiles v(t), phi(t) (and a(t), omega(t)) with their bounds (2);
- Fig. 12: the coarse path against the tunnel solutions for N_R in {40, 60, 200} and the full
  collision-avoidance OCP;
- Fig. 13: the tunnels (front-disc boxes blue, rear-disc boxes green; footprint boxes orange).

Plotting helpers take a matplotlib ``Axes`` and never show anything; ``figures_for_case``
writes PNGs with the Agg canvas (no pyplot state); :func:`coarse_stage` gives the Traj_P they
start from. The command line is ``python -m experiments.paper_figures``. Imports matplotlib
and CasADi.

Units on every axis: metres, seconds, radians.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch

from .coarse import hybrid_astar
from .coarse.time_course import time_course
from .datatypes import Scenario, Trajectory
from .geometry import car_corners, obstacle_map, verify_trajectory
from .optim.full_ocp import solve_full_ocp
from .tunnel_stage import (
    OptimiserConfig,
    optimise,
    solve_on_tunnels,
    with_start_dwell,
    with_steering_dwells,
)
from .tunnels import TunnelSet
from .vehicle import VehicleParams

__all__ = [
    "draw_scenario",
    "draw_footprints",
    "plot_trajectory",
    "plot_profiles",
    "plot_tunnels",
    "plot_nr_sweep",
    "figures_for_case",
    "coarse_stage",
]

_FRONT = "tab:blue"
_REAR = "tab:green"
_FOOT = "tab:orange"


# ------------------------------------------------------------------------------ helpers
def draw_scenario(ax, scenario: Scenario, vehicle: VehicleParams, start_goal: bool = True) -> None:
    """Obstacles (grey), the planning region (dotted) and the start / goal footprints."""
    for poly in scenario.obstacles:
        ax.add_patch(PolygonPatch(poly, closed=True, fc="0.55", ec="0.25", lw=0.8, zorder=1))
    x0, y0, x1, y1 = scenario.region
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], ":", color="0.5", lw=0.8)
    if start_goal:
        for cfg, col, lab in (
            (scenario.start, "tab:green", "start"),
            (scenario.goal, "tab:red", "goal"),
        ):
            c = car_corners(cfg.pose, vehicle)
            ax.add_patch(
                PolygonPatch(c, closed=True, fill=False, ec=col, lw=1.6, zorder=4, label=lab)
            )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _view(ax, scenario: Scenario, trajs: Sequence[Trajectory], vehicle: VehicleParams, pad=4.0):
    pts = [car_corners(t.poses, vehicle).reshape(-1, 2) for t in trajs if t is not None]
    pts.append(
        car_corners(np.stack([scenario.start.pose, scenario.goal.pose]), vehicle).reshape(-1, 2)
    )
    p = np.concatenate(pts)
    lo = p.min(axis=0) - pad
    hi = p.max(axis=0) + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def draw_footprints(
    ax, traj: Trajectory, vehicle: VehicleParams, n: int = 25, color="tab:blue"
) -> None:
    """The car rectangle at ``n`` instants evenly spaced in time."""
    times = np.linspace(traj.t[0], traj.t[-1], n)
    poses = traj.sample(times)[0][:, :3]
    for c in car_corners(poses, vehicle):
        ax.add_patch(
            PolygonPatch(c, closed=True, fill=False, ec=color, lw=0.6, alpha=0.7, zorder=3)
        )


# ------------------------------------------------------------------------- Figs. 8-10
def plot_trajectory(
    ax,
    scenario: Scenario,
    traj: Trajectory,
    vehicle: VehicleParams,
    coarse: Trajectory | None = None,
    n_footprints: int = 25,
    title: str | None = None,
) -> None:
    """Fig. 8-10 style: obstacles, the path of P, footprints, and the coarse path if given."""
    draw_scenario(ax, scenario, vehicle)
    if coarse is not None:
        ax.plot(coarse.x, coarse.y, "--", color="0.3", lw=1.0, label="coarse path (hybrid A*)")
    draw_footprints(ax, traj, vehicle, n_footprints)
    ax.plot(traj.x, traj.y, "-", color="tab:blue", lw=1.6, label="optimised path of P")
    _view(ax, scenario, [traj, coarse], vehicle)
    ax.legend(loc="best", fontsize=7)
    ax.set_title(title or f"{scenario.name}: t_f = {traj.duration:.4f} s")


# ---------------------------------------------------------------------------- Fig. 11
def plot_profiles(axes: Sequence, traj: Trajectory, vehicle: VehicleParams) -> None:
    """Fig. 11 style on four axes: v(t), phi(t), a(t), omega(t), with the bounds (2) dashed.

    States are drawn through the nodes; controls as the piecewise-constant values of explicit
    Euler (``controls[k]`` over ``[t_k, t_{k+1})``).
    """
    if len(axes) != 4:
        raise ValueError(f"plot_profiles needs 4 axes (v, phi, a, omega), got {len(axes)}")
    specs = (
        ("v [m/s]", traj.v, vehicle.v_max, False),
        ("phi [rad]", traj.phi, vehicle.phi_max, False),
        ("a [m/s^2]", traj.a, vehicle.a_max, True),
        ("omega [rad/s]", traj.omega, vehicle.omega_max, True),
    )
    for ax, (lab, y, bound, step) in zip(axes, specs, strict=True):
        if step:
            ax.step(traj.t[:-1], y[:-1], where="post", color="tab:blue", lw=1.2)
        else:
            ax.plot(traj.t, y, color="tab:blue", lw=1.2)
        for b in (-bound, bound):
            ax.axhline(b, ls="--", color="tab:red", lw=0.8)
        ax.set_ylabel(lab)
        ax.set_xlim(traj.t[0], traj.t[-1])
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")


# ---------------------------------------------------------------------------- Fig. 13
def plot_tunnels(
    ax,
    scenario: Scenario,
    tunnel_set: TunnelSet,
    vehicle: VehicleParams,
    reference: Trajectory | None = None,
    every: int = 1,
) -> None:
    """Fig. 13 style: front-disc boxes blue, rear-disc boxes green, footprint boxes orange.

    Only the boxes that constrain their point are drawn (a mixed tunnel shows discs where they
    fit and footprints elsewhere); ``every`` thins them.
    """
    draw_scenario(ax, scenario, vehicle)
    n = tunnel_set.n_discs
    for ti, tun in enumerate(tunnel_set.tunnels):
        if tun.label.startswith("disc"):
            j = int(tun.label.split()[1])
            col = _FRONT if j == n - 1 else (_REAR if j == 0 else "tab:purple")
        elif tun.label == "corner RR":
            col = _FOOT
        else:
            continue  # the four corner tunnels share one box
        act = tunnel_set.active[ti]
        for k in range(0, tun.n_boxes, every):
            if act[k]:
                ax.add_patch(
                    PolygonPatch(
                        tun.vertices[k], closed=True, fill=False, ec=col, lw=0.5, alpha=0.8
                    )
                )
        if tun.label.startswith("disc"):
            ax.plot(
                [], [], color=col, lw=1, label=f"{'front' if j == n - 1 else 'rear'} disc boxes"
            )
    if np.any(tunnel_set.node_form == "footprint"):
        ax.plot([], [], color=_FOOT, lw=1, label="footprint boxes")
    if reference is not None:
        ax.plot(reference.x, reference.y, "-", color="k", lw=0.8, label="reference path of P")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(f"{scenario.name}: tunnels, N_R = {tunnel_set.n_boxes - 1} ({tunnel_set.form})")


# ---------------------------------------------------------------------------- Fig. 12
def plot_nr_sweep(
    ax,
    scenario: Scenario,
    vehicle: VehicleParams,
    coarse: Trajectory,
    solutions: Mapping[str, Trajectory | None],
    full: Trajectory | None = None,
) -> None:
    """Fig. 12 style: the coarse path, the tunnel solutions per N_R, the full OCP's optimum."""
    draw_scenario(ax, scenario, vehicle)
    ax.plot(coarse.x, coarse.y, "--", color="0.3", lw=1.2, label="coarse path (hybrid A*)")
    styles = ["-", "-.", ":", (0, (5, 1))]
    for i, (lab, tr) in enumerate(solutions.items()):
        if tr is None:
            continue
        ax.plot(
            tr.x, tr.y, ls=styles[i % len(styles)], lw=1.4, label=f"{lab} (t_f {tr.duration:.3f} s)"
        )
    if full is not None:
        ax.plot(
            full.x, full.y, "-", color="k", lw=1.0, label=f"full OCP (t_f {full.duration:.3f} s)"
        )
    _view(ax, scenario, [coarse, full, *solutions.values()], vehicle)
    ax.legend(loc="best", fontsize=7)
    ax.set_title(f"{scenario.name}: coarse path vs tunnel OCP vs full OCP")


# ------------------------------------------------------------------------------- driver
def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    return path


def figures_for_case(
    scenario: Scenario,
    vehicle: VehicleParams,
    coarse: Trajectory,
    out_dir: Path,
    config: OptimiserConfig | None = None,
    n_r_values: Sequence[int] = (40, 60, 200),
    full: bool = True,
) -> dict[str, Path]:
    """Plan the case from its Traj_P ``coarse`` (local frame) and write Figs. 8-13 as PNGs.

    Returns the written paths by figure name. ``full=False`` skips the full OCP (slow on
    cluttered cases).
    """
    config = OptimiserConfig() if config is None else config
    out_dir = Path(out_dir)
    omap = obstacle_map(scenario)
    written: dict[str, Path] = {}
    res = optimise(scenario, coarse, None, vehicle, omap, config)
    stem = scenario.name
    if res.trajectory is not None:
        fig = Figure(figsize=(7, 6))
        plot_trajectory(fig.add_subplot(), scenario, res.trajectory, vehicle, coarse)
        written["trajectory"] = _save(fig, out_dir / f"{stem}_fig08_trajectory.png")
        fig = Figure(figsize=(7, 8))
        axes = fig.subplots(4, 1, sharex=True)
        plot_profiles(axes, res.trajectory, vehicle)
        axes[0].set_title(f"{stem}: profiles (bounds dashed)")
        written["profiles"] = _save(fig, out_dir / f"{stem}_fig11_profiles.png")
    # Fig. 12 / 13: N_R sweep with N_fe fixed (the paper's experiment), no refinement
    ref = coarse
    if config.steering_dwells:
        ref = with_steering_dwells(ref, scenario.start.phi, scenario.goal.phi, vehicle)
    if scenario.start.v == 0.0 and scenario.start.a == 0.0:
        ref = with_start_dwell(ref, config.n_fe)
    sols: dict[str, Trajectory | None] = {}
    tunnels: dict[int, TunnelSet] = {}
    form = res.info.get("form") or config.form
    form = "mixed" if form == "discs" and config.form != "discs" else form
    for n_r in n_r_values:
        ts, sol, _, _ = solve_on_tunnels(
            scenario, ref, ref, vehicle, omap, config, form=form, n_boxes=n_r + 1
        )
        tunnels[n_r] = ts
        ok = sol is not None and sol.success
        ok = ok and verify_trajectory(sol.trajectory, omap, vehicle).ok
        sols[f"tunnel N_R = {n_r}"] = sol.trajectory if ok else None
    full_traj = None
    if full:
        fs = solve_full_ocp(scenario, ref, vehicle, config.weights, n_fe=config.n_fe)
        full_traj = fs.trajectory if fs.success else None
    fig = Figure(figsize=(7, 6))
    plot_nr_sweep(fig.add_subplot(), scenario, vehicle, coarse, sols, full_traj)
    written["nr_sweep"] = _save(fig, out_dir / f"{stem}_fig12_nr_sweep.png")
    picks = [n for n in (min(n_r_values), max(n_r_values)) if n in tunnels]
    fig = Figure(figsize=(7 * len(picks), 6))
    for i, n_r in enumerate(picks):
        plot_tunnels(fig.add_subplot(1, len(picks), i + 1), scenario, tunnels[n_r], vehicle, ref)
        _view(fig.axes[-1], scenario, [ref], vehicle)
    written["tunnels"] = _save(fig, out_dir / f"{stem}_fig13_tunnels.png")
    return written


def coarse_stage(scenario: Scenario, vehicle: VehicleParams) -> tuple[Trajectory | None, str]:
    """Traj_P from the project's coarse stage (hybrid A* + minimum-time course), or None and
    why not."""
    res = hybrid_astar(scenario, vehicle)
    if not res.success:
        return None, res.message or res.status.value
    return time_course(res.path, vehicle).trajectory(), ""
