"""The NLP of problem (5) with pluggable path constraints: :class:`StageProblem`, shared by
the tunnel OCP and the full collision-avoidance OCP.

Both solve problem (5) of the paper: cost (4), kinematics (1) discretised by explicit
first-order Runge-Kutta (forward Euler) on ``N`` finite elements, bounds (2), boundary
conditions (3) on all seven profiles at both ends, and a free final time ``t_f``. They differ
only in their path constraints (within-tunnel boxes, or every obstacle).

One job, one class: build this NLP, hand it to its solver (over the expression graph or as
compiled code from :mod:`planners.optim.codegen`) and solve it; it runs past 600 lines
because the layout helpers, the solver set-up and the solve belong to that one structure.

Stage structure (what fatrop needs, and harmless for ipopt). Stage ``k = 0..N`` holds

- the state ``s_k = [x, y, theta, v, phi, T]`` where ``T`` is ``t_f`` carried along as a state
  with ``T_{k+1} = T_k`` (a free final time without a global variable), and
- for ``k < N`` the control ``u_k = [a, omega]`` acting over ``[t_k, t_{k+1})``, followed by any
  per-stage auxiliary variables (the full OCP's dual variables); stage ``N`` holds only the
  auxiliary variables.

Decision vector ``w = [s_0, u_0, s_1, u_1, ..., s_N, u_N]``; constraint vector
``g = [s_1 - F(s_0, u_0), path_0, s_2 - F(s_1, u_1), path_1, ..., path_N]`` with the
gap-closing form ``x_{k+1} - F(x_k, u_k)`` fatrop's structure detection expects. Boundary
conditions and bounds (2) are simple bounds on ``w`` (``lbx = ubx`` fixes a variable), so one
built solver serves every scenario: all case data enters through parameters and bounds.

The terminal controls ``a(t_f), omega(t_f)`` of eq. (3) act on no interval under explicit
Euler; they are not decision variables and the returned trajectory carries the boundary
values in ``controls[N]``. The initial ones fix ``u_0``.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np

from ..datatypes import PlanStatus, Trajectory
from ..interrupts import reraise_interrupt
from ..kinematics import bicycle_rhs
from ..vehicle import VehicleParams
from . import codegen
from .boundary import Boundary, prepare_guess
from .settings import OcpSolution, OcpWeights, SolverSettings

__all__ = ["StageProblem", "NX", "NU"]

NX = 6  # x, y, theta, v, phi, T
NU = 2  # a, omega
_TF_MIN = 0.05  # s, lower bound on t_f (keeps dt > 0)


# ------------------------------------------------------------------------- deadline
class _DeadlineCallback(ca.Callback):
    """ipopt iteration callback that asks the solver to stop once ``deadline`` has passed.

    (fatrop does not call iteration callbacks in CasADi 3.8; it is bounded by ``max_iter``.)
    """

    def __init__(self, nx: int, ng: int, np_: int):
        ca.Callback.__init__(self)
        self._sizes = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "f": 1, "lam_p": np_}
        self.deadline: float | None = None
        self.fired = False
        self.construct("deadline", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = self._sizes.get(ca.nlpsol_out(i), 0)
        return ca.Sparsity.dense(n) if n else ca.Sparsity(0, 0)

    def eval(self, arg):
        if self.deadline is not None and time.perf_counter() > self.deadline:
            self.fired = True
            return [1]
        return [0]


class _NoDeadline:
    deadline: float | None = None
    fired = False


# ------------------------------------------------------------------------- stage problem
def _source_files(path) -> tuple[str, ...] | None:
    """The source file defining the path builder ``path`` (hashed into a structure key), or
    None when it has none (a builtin or a callable object: the oracle key is used then)."""
    code = getattr(path, "__code__", None)
    name = getattr(code, "co_filename", None)
    return (name,) if name and name.endswith(".py") else None


class StageProblem:
    """A built, reusable NLP solver for problem (5) with user-supplied stage path constraints.

    ``path(k_is_last, s, u_aux, p_k, p_glob) -> SX column`` gives the path rows of one stage
    (``s``: the 6 states, ``u_aux``: the auxiliary variables of the stage, ``p_k``: the
    stage parameters, ``p_glob``: the global parameters after [L_W, w1, w2]). Rows are
    bounded by ``lbg``/``ubg`` at solve time. Everything the case changes (boundary values,
    bounds, tunnel boxes, obstacles) enters through parameters or bounds, so the instance is
    built once and reused. ``n_path_first = 0`` (or ``n_path_last = 0``) gives stage 0 (or N),
    whose states eq. (3) fixes, no path rows. ``t_f`` is bounded at stage N only (the copies
    ``T_k`` equal it through the dynamics; bounding every copy adds N inequalities for nothing).

    ``path_with_controls``: ``path`` receives the stage's controls followed by its auxiliary
    variables (stage N: only the auxiliary ones) and the whole global vector (L_W first), for
    path rows that depend on the motion over the element.

    ``compiled`` says whether the NLP functions run as compiled code (see
    :mod:`planners.optim.codegen` and :meth:`use_compiled`); the numbers are the same either way.

    ``structure``: a tuple (ints, strings, bools) that, together with the source of the module
    defining ``path``, determines the path rows (e.g. ``("tunnel_rows", n_rows, n_mid,
    ends_free)``). With it the compiled library is looked up under a key computed from the
    structure, the sizes and a hash of the source files (:func:`codegen.structure_key`), and a
    process that finds the library never builds the expression graph. Without it the key
    hashes the serialised graph. The graph (``_nlp``, ``_oracle``) is built on first use.
    """

    def __init__(
        self,
        n: int,
        n_aux: int,
        n_path: int,
        n_stage_param: int,
        n_glob_param: int,
        path,
        settings: SolverSettings,
        n_aux_last: int | None = None,
        n_path_last: int | None = None,
        n_path_first: int | None = None,
        path_with_controls: bool = False,
        structure: tuple | None = None,
    ):
        t0 = time.perf_counter()
        if n < 2:
            raise ValueError(f"number of finite elements must be >= 2, got {n!r}")
        if n_path_first not in (None, 0, n_path):
            raise ValueError(f"n_path_first must be None, 0 or n_path, got {n_path_first!r}")
        self.n = n
        self.n_aux = n_aux
        self.n_aux_last = n_aux if n_aux_last is None else n_aux_last
        self.n_path = n_path
        self.n_path_last = n_path if n_path_last is None else n_path_last
        self.n_path_first = n_path if n_path_first is None else n_path_first
        self.n_stage_param = n_stage_param
        self.n_glob_param = n_glob_param
        self.settings = settings

        # ------------------------------------------------------------ layout (no graph needed)
        nx_list = [NX] * (n + 1)
        nu_list = [NU + n_aux] * n + [self.n_aux_last]
        ng_list = [self.n_path] * n + [self.n_path_last]
        if self.n_path_first == 0:
            ng_list[0] = 0
        self.nw = int(sum(nx_list) + sum(nu_list))
        self.ng = int(NX * n + sum(ng_list))
        self.np = int((n + 1) * n_stage_param + 3 + n_glob_param)
        self._nx_list, self._nu_list, self._ng_list = nx_list, nu_list, ng_list
        # offsets of each stage in w
        offs = np.concatenate(
            [[0], np.cumsum([a + b for a, b in zip(nx_list, nu_list, strict=True)])]
        )
        self._w_off = offs.astype(int)
        self._state_idx = self._w_off[:-1, None] + np.arange(NX)[None, :]  # (n+1, 6)
        self._ctrl_idx = self._w_off[:-2, None] + NX + np.arange(NU)[None, :]  # (n, 2)
        aux = [np.arange(self._w_off[k + 1] - self.n_aux, self._w_off[k + 1]) for k in range(n)]
        aux.append(np.arange(self._w_off[n + 1] - self.n_aux_last, self._w_off[n + 1]))
        self._aux_idx = np.concatenate(aux).astype(int)
        goffs = [0]
        for k in range(n + 1):
            goffs.append(goffs[-1] + (NX if k < n else 0) + ng_list[k])
        self._g_off = np.array(goffs, dtype=int)
        self._path_mask = np.zeros(self.ng, dtype=bool)
        for k in range(n + 1):
            self._path_mask[self.path_slice(k)] = True

        # ------------------------------------------------------------ the NLP (built on demand)
        # The expression graph is only needed to build the solver over it, to compile it, or
        # for the oracle key; a compiled library found under the structure key needs none.
        self._graph_box: dict[str, Any] = {"path": path, "path_with_controls": path_with_controls}
        self._structure = None
        files = _source_files(path) if structure is not None else None
        if files is not None:
            self._structure = (
                *tuple(structure),
                "|stage_problem|",
                n,
                n_aux,
                self.n_aux_last,
                n_path,
                self.n_path_last,
                self.n_path_first,
                n_stage_param,
                n_glob_param,
                bool(path_with_controls),
            )
            self._structure_files = files
        self._setup_solver(settings)
        self.build_time = time.perf_counter() - t0

    # ---------------------------------------------------------------------- the graph
    @property
    def _nlp(self) -> dict:
        """The NLP ``{"x", "f", "g", "p"}`` over SX (built on first use, shared by twins)."""
        return self._graph()["nlp"]

    @property
    def _oracle(self) -> ca.Function:
        """The NLP oracle ``(x, p) -> (f, g)`` (built on first use, shared by twins)."""
        return self._graph()["oracle"]

    @property
    def graph_built(self) -> bool:
        """Whether the expression graph has been built (a compiled solver needs none)."""
        return "nlp" in self._graph_box

    def _graph(self) -> dict:
        box = self._graph_box
        if "nlp" not in box:
            nlp = self._build_graph(box["path"], box["path_with_controls"])
            box["oracle"] = ca.Function(
                "nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"]
            )
            box["nlp"] = nlp
        return box

    def _build_graph(self, path, path_with_controls: bool) -> dict:
        """Cost (4), the Euler dynamics and the path rows over SX, in the layout above."""
        n, n_aux, n_stage_param = self.n, self.n_aux, self.n_stage_param
        n_path = self.n_path
        S = [ca.SX.sym(f"s{k}", NX) for k in range(n + 1)]
        U = [ca.SX.sym(f"u{k}", NU + n_aux) for k in range(n)]
        U.append(ca.SX.sym(f"u{n}", self.n_aux_last))
        P = [ca.SX.sym(f"p{k}", n_stage_param) for k in range(n + 1)]
        G = ca.SX.sym("glob", 3 + self.n_glob_param)  # L_W, w1, w2, then the problem's own
        w_parts, g_parts = [], []

        # One stage of each part as a CasADi Function, called once per stage: the NLP graph is
        # built in C++ rather than element by element in Python.
        s_sym = ca.SX.sym("s", NX)
        u_sym = ca.SX.sym("u", NU)
        dt_sym = s_sym[5] / n
        # ------------------------------------------------------------ objective (4)
        stage_cost = ca.Function(
            "stage_cost",
            [s_sym, u_sym, G],
            [dt_sym * (G[1] * u_sym[0] ** 2 + G[2] * u_sym[1] ** 2)],
        )
        J = S[n][5]  # t_f
        for k in range(n):
            J = J + stage_cost(S[k], U[k][:NU], G)

        # ------------------------------------------------------------ dynamics (1), explicit Euler
        rhs = bicycle_rhs(*[s_sym[i] for i in range(5)], u_sym[0], u_sym[1], G[0], ns=ca)
        step = ca.Function(
            "euler",
            [s_sym, u_sym, G],
            [ca.vertcat(*[s_sym[i] + dt_sym * rhs[i] for i in range(5)], s_sym[5])],
        )

        def stage_path(last: bool):
            if last and self.n_path_last == 0:
                return None
            n_a = self.n_aux_last if last else n_aux
            if path_with_controls and not last:
                n_a += NU
            a_sym = ca.SX.sym("aux", n_a)
            p_sym = ca.SX.sym("p", n_stage_param)
            rows = path(last, s_sym, a_sym, p_sym, G if path_with_controls else G[3:])
            rows = ca.SX(0, 1) if rows is None else rows
            expect = self.n_path_last if last else n_path
            if rows.numel() != expect:
                raise ValueError(f"path gave {rows.numel()} rows, expected {expect}")
            return ca.Function("path", [s_sym, a_sym, p_sym, G], [rows])

        path_mid, path_last = stage_path(False), stage_path(True)
        for k in range(n + 1):
            w_parts += [S[k], U[k]]
            if k < n:
                g_parts.append(S[k + 1] - step(S[k], U[k][:NU], G))  # x_{k+1} - F(x_k, u_k)
            # -------------------------------------------------------- path constraints
            if (k == 0 and self.n_path_first == 0) or (k == n and self.n_path_last == 0):
                continue
            aux = U[k][(0 if path_with_controls else NU) :] if k < n else U[k]
            rows = (path_last if k == n else path_mid)(S[k], aux, P[k], G)
            g_parts.append(rows)

        w = ca.vertcat(*w_parts)
        g = ca.vertcat(*g_parts)
        p = ca.vertcat(*P, G)
        if (int(w.numel()), int(g.numel()), int(p.numel())) != (self.nw, self.ng, self.np):
            raise AssertionError("the NLP graph does not match its layout")  # pragma: no cover
        return {"x": w, "f": J, "g": g, "p": p}

    def with_settings(self, settings: SolverSettings) -> StageProblem:
        """The same NLP with other solver settings: the expression graph, the oracle and the
        layout are shared with this instance, only the solver is built (the same solver a
        fresh :class:`StageProblem` of this structure with ``settings`` would build)."""
        t0 = time.perf_counter()
        twin = object.__new__(StageProblem)
        twin.__dict__.update({k: v for k, v in self.__dict__.items() if k in self._SHARED})
        twin._setup_solver(settings)
        twin.build_time = time.perf_counter() - t0
        return twin

    #: what :meth:`with_settings` shares (everything but the solver and its settings)
    _SHARED = frozenset(
        "n n_aux n_aux_last n_path n_path_last n_path_first n_stage_param n_glob_param nw ng np "
        "_nx_list _nu_list _ng_list _w_off _state_idx _ctrl_idx _aux_idx _g_off _path_mask "
        "_graph_box _structure _structure_files".split()
    )

    def _setup_solver(self, settings: SolverSettings) -> None:
        """The solver options of ``settings`` and, unless compiled code replaces it, the
        solver over the expression graph."""
        self.settings = settings
        n = self.n
        nx_list, nu_list, ng_list = self._nx_list, self._nu_list, self._ng_list
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if settings.jit:
            opts.update(
                jit=True, compiler="shell", jit_options={"flags": ["-O1"], "verbose": False}
            )
        self._deadline = _NoDeadline()
        if settings.name == "fatrop":
            opts.update(
                structure_detection="manual",
                N=n,
                nx=nx_list,
                nu=nu_list,
                ng=ng_list,
                fatrop={
                    "print_level": 5 if settings.verbose else 0,
                    "max_iter": int(settings.max_iter),
                    "tol": float(settings.tol),
                    **({"mu_init": settings.mu_init} if settings.mu_init else {}),
                    **(
                        {"constr_viol_tol": settings.constr_viol_tol}
                        if settings.constr_viol_tol
                        else {}
                    ),
                },
            )
        else:
            self._deadline = _DeadlineCallback(self.nw, self.ng, self.np)
            opts["iteration_callback"] = self._deadline
            opts["ipopt"] = {
                "print_level": 5 if settings.verbose else 0,
                "sb": "yes",
                "max_iter": int(settings.max_iter),
                "tol": float(settings.tol),
                "linear_solver": settings.linear_solver,
                **({"mu_init": settings.mu_init} if settings.mu_init else {}),
                **(
                    {"constr_viol_tol": settings.constr_viol_tol}
                    if settings.constr_viol_tol
                    else {}
                ),
            }
        self._opts = opts
        self._sx_solver: ca.Function | None = None
        self.solver: ca.Function | None = None
        self.compiled = False
        self.library: str | None = None
        self.codegen_message = ""
        # with compiled code in the cache, the solver over the expression graph is never built
        if (
            settings.codegen == "off"
            or settings.jit
            or not self.use_compiled(compile=settings.codegen == "compile")
        ):
            self.solver = self._graph_solver()

    def _graph_solver(self) -> ca.Function:
        """The solver over the NLP's expression graph (built on first use)."""
        if self._sx_solver is None:
            self._sx_solver = ca.nlpsol("ocp", self.settings.name, self._nlp, self._opts)
        return self._sx_solver

    # ---------------------------------------------------------------------- compiled code
    def library_key(self) -> str:
        """The cache key of this problem's compiled NLP functions: from the structure when the
        problem has one (no graph needed), else from the serialised oracle."""
        if self._structure is not None:
            try:
                return codegen.library_key(
                    self._structure, self.settings.name, files=self._structure_files
                )
            except OSError:  # a source file cannot be read: hash the graph instead
                pass
        return codegen.library_key(self._oracle, self.settings.name)

    def _check_sizes(self, solver: ca.Function) -> None:
        """A loaded solver must take this problem's variables, parameters and rows."""
        got = tuple(solver.size_in(name) for name in ("x0", "p", "lbg"))
        want = ((self.nw, 1), (self.np, 1), (self.ng, 1))
        if got != want:
            raise ValueError(f"the library's NLP has sizes {got}, this problem {want}")

    def use_compiled(self, compile: bool = False, directory=None) -> bool:
        """Switch to the compiled NLP functions of this structure if they are in the cache
        (``compile``: compile them first when they are not). Returns whether compiled code is
        in use; on any trouble the uncompiled solver stays (``codegen_message`` says why)."""
        if self.compiled:
            return True
        try:
            if not compile and not codegen.has_libraries(directory):
                self.codegen_message = "no compiled library in the cache"
                return False
            key = self.library_key()
            lib = codegen.cached_library(key, directory)
            if lib is None and compile:
                lib = codegen.compile_library(self._graph_solver(), key, directory)
            if lib is None:
                self.codegen_message = "no compiled library in the cache"
                return False
            solver = ca.nlpsol("ocp", self.settings.name, str(lib), self._opts)
            self._check_sizes(solver)
            self.solver = solver
        except Exception as exc:  # no compiler, unwritable cache, a broken library file
            self.codegen_message = (
                f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            )
            return False
        self.compiled = True
        self.library = str(lib)
        self.codegen_message = ""
        return True

    # ---------------------------------------------------------------------- layout helpers
    def stage_slices(self, k: int) -> tuple[slice, slice]:
        """Slices of stage ``k``'s states and controls/aux in ``w``."""
        o = self._w_off[k]
        return slice(o, o + NX), slice(o + NX, self._w_off[k + 1])

    def path_slice(self, k: int) -> slice:
        """Slice of stage ``k``'s path rows in ``g``."""
        start = self._g_off[k] + (NX if k < self.n else 0)
        return slice(start, self._g_off[k + 1])

    def gap_slice(self, k: int) -> slice:
        return slice(self._g_off[k], self._g_off[k] + NX)

    # ---------------------------------------------------------------------- solve
    def solve(
        self,
        vehicle: VehicleParams,
        weights: OcpWeights,
        boundary: Boundary,
        guess: Trajectory,
        stage_params: np.ndarray,
        glob_params: np.ndarray,
        lbg_path: np.ndarray,
        ubg_path: np.ndarray,
        aux_guess: np.ndarray | None = None,
        aux_bounds: tuple[np.ndarray, np.ndarray] | None = None,
        time_limit: float | None = None,
        tf_bounds: tuple[float, float] | None = None,
    ) -> OcpSolution:
        """Solve once. ``guess`` is resampled to the N+1 nodes (its t_f guesses T).

        ``stage_params``: (N+1, n_stage_param); ``lbg_path``/``ubg_path``: flat path-row bounds in
        stage order; ``aux_guess``/``aux_bounds``: flat auxiliary values in stage order.
        Never raises for solver trouble: returns OCP_FAILED / TIMEOUT.
        """
        settings = self.settings
        limit = settings.time_limit if time_limit is None else time_limit
        t_start = time.perf_counter()
        # caller mistakes (wrong sizes) raise ValueError here; solver trouble does not
        x0, lbx, ubx = self._initial_and_bounds(
            vehicle, boundary, guess, aux_guess, aux_bounds, tf_bounds
        )
        p = np.concatenate(
            [
                np.asarray(stage_params, float).reshape(-1),
                [vehicle.wheelbase, weights.w1, weights.w2],
                np.asarray(glob_params, float).reshape(-1),
            ]
        )
        lbg = np.zeros(self.ng)
        ubg = np.zeros(self.ng)
        lbp = np.asarray(lbg_path, float).reshape(-1)
        ubp = np.asarray(ubg_path, float).reshape(-1)
        mask = self._path_mask
        if lbp.size != mask.sum() or ubp.size != mask.sum():
            raise ValueError(
                f"path bounds have {lbp.size}/{ubp.size} rows, the problem {mask.sum()}"
            )
        lbg[mask] = lbp
        ubg[mask] = ubp
        if p.size != self.np:
            raise ValueError(f"parameter vector has {p.size} entries, the problem {self.np}")
        try:
            solver = self.solver
            self._deadline.deadline = None if limit is None else time.perf_counter() + limit
            self._deadline.fired = False
            t0, c0 = time.perf_counter(), time.process_time()
            res = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            solve_time = time.perf_counter() - t0
            cpu_time = time.process_time() - c0
            stats = solver.stats()
        except Exception as exc:  # CasADi raises RuntimeError for evaluation errors
            reraise_interrupt(exc)  # ... but a Ctrl-C during the solve stays a stop
            return OcpSolution(
                PlanStatus.OCP_FAILED,
                None,
                settings.name,
                "exception",
                0,
                time.perf_counter() - t_start,
                message=f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
            )
        wsol = np.asarray(res["x"]).reshape(-1)
        iters = int(stats.get("iter_count", -1))
        rstat = str(stats.get("return_status", stats.get("unified_return_status", "")))
        success = bool(stats.get("success", False))
        f = float(np.asarray(res["f"]).reshape(-1)[0])
        traj = None
        finite = bool(np.all(np.isfinite(wsol))) and math.isfinite(f)
        if finite:
            traj = self._trajectory(wsol, boundary)
        if traj is None:
            finite = False
        # ipopt is stopped by the deadline callback; fatrop cannot be interrupted (it is bounded
        # by max_iter), so a converged fatrop run past the limit is kept and a failed one that
        # overran is a time-out
        timed_out = self._deadline.fired or (
            limit is not None and solve_time > limit and not (success and finite)
        )
        if success and finite and not self._deadline.fired:
            status = PlanStatus.OK
        elif timed_out:
            status = PlanStatus.TIMEOUT
        else:
            status = PlanStatus.OCP_FAILED
        extra: dict[str, Any] = {"cpu_time": cpu_time}
        if self.n_aux or self.n_aux_last:
            extra["aux"] = self._aux(wsol)
        return OcpSolution(
            status,
            traj,
            settings.name,
            rstat,
            iters,
            solve_time,
            objective=f if math.isfinite(f) else None,
            message=""
            if status is PlanStatus.OK
            else ("non-finite solution" if not finite else rstat),
            extra=extra,
        )

    # ---------------------------------------------------------------------- internals
    def _initial_and_bounds(self, vehicle, boundary, guess, aux_guess, aux_bounds, tf_bounds):
        n = self.n
        if not isinstance(guess, Trajectory):
            raise ValueError(f"initial guess must be a Trajectory, got {type(guess).__name__}")
        states, controls, tf = prepare_guess(guess, n, boundary, vehicle)
        lo_tf, hi_tf = tf_bounds if tf_bounds is not None else (_TF_MIN, max(1000.0, 20 * tf))
        x0 = np.zeros(self.nw)
        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        si, ui, ai = self._state_idx, self._ctrl_idx, self._aux_idx
        x0[si[:, :5]] = states
        x0[si[:, 5]] = tf
        lbx[si[:, 3]], ubx[si[:, 3]] = -vehicle.v_max, vehicle.v_max
        lbx[si[:, 4]], ubx[si[:, 4]] = -vehicle.phi_max, vehicle.phi_max
        u_lo = np.array([-vehicle.a_max, -vehicle.omega_max])
        u_hi = -u_lo
        x0[ui] = np.clip(controls[:n], u_lo, u_hi)
        lbx[ui], ubx[ui] = u_lo, u_hi
        if len(ai):
            if aux_guess is not None:
                x0[ai] = np.asarray(aux_guess, float).reshape(-1)
            if aux_bounds is not None:
                lbx[ai] = np.asarray(aux_bounds[0], float).reshape(-1)
                ubx[ai] = np.asarray(aux_bounds[1], float).reshape(-1)
        # boundary conditions (3); t_f bounded once (at stage N)
        s0, _ = self.stage_slices(0)
        sN, _ = self.stage_slices(n)
        lbx[sN.start + 5] = lo_tf
        ubx[sN.start + 5] = hi_tf
        for sl, val in ((s0, boundary.start_state), (sN, boundary.goal_state)):
            idx = np.arange(sl.start, sl.start + 5)
            lbx[idx] = ubx[idx] = x0[idx] = val
        _, u0 = self.stage_slices(0)
        idx = np.arange(u0.start, u0.start + NU)
        lbx[idx] = ubx[idx] = x0[idx] = np.clip(boundary.start_control, u_lo, u_hi)
        x0 = np.clip(x0, lbx, ubx)
        return x0, lbx, ubx

    def _trajectory(self, wsol: np.ndarray, boundary: Boundary) -> Trajectory | None:
        n = self.n
        states = wsol[self._state_idx[:, :5]]
        tf = wsol[self._state_idx[n, 5]]
        controls = np.empty((n + 1, 2))
        controls[:n] = wsol[self._ctrl_idx]
        controls[n] = boundary.goal_control
        if tf is None or not (tf > 0):
            return None
        try:
            return Trajectory(np.linspace(0.0, float(tf), n + 1), states, controls)
        except ValueError:
            return None

    def _aux(self, wsol: np.ndarray) -> np.ndarray:
        return wsol[self._aux_idx]
