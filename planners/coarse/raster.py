"""Raster algorithms of the coarse search: an exact Euclidean distance transform and shortest
grid distances on an 8-connected grid, in numpy.

They stand in for ``scipy.ndimage.distance_transform_edt`` and
``scipy.sparse.csgraph.dijkstra``, whose import alone (about half a second) costs a fresh
planner process more than a usual search, and return the same numbers: :func:`distance_transform` the same exact distances (square roots of the same
integers), :func:`grid_distances` the same floating-point sums (the least, over all grid
paths, of the edge weights added one by one from the source, which is what Dijkstra returns).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from .._numeric import unique

__all__ = ["SCIPY_IMPORT_SECONDS", "distance_transform", "grid_distances"]

# A process computes transforms here, without importing scipy, until they would have cost it
# more than that import (about half a second, mostly scipy's array-API layer); from then on,
# and for any grid whose transform alone would cost more, scipy's C code (several times
# faster) does them. A one-off CLI plan therefore never imports scipy for a usual scene, and a
# long-running process pays the import once. The numbers are the same either way.
SCIPY_IMPORT_SECONDS = 0.5
NUMPY_SECONDS_PER_CELL = 3e-7  # what the numpy transform costs per grid cell (estimate)
_numpy_seconds = 0.0  # spent so far in this process by the numpy transform


def _scipy_loaded(name: str) -> bool:
    return name in sys.modules


def _column_distance(occ: np.ndarray) -> np.ndarray:
    """Distance (cells, float; inf if none) to the nearest True in the same column (axis 0)."""
    n = occ.shape[0]
    idx = np.arange(n, dtype=np.float64)[:, None]
    last = np.where(occ, idx, -np.inf)
    np.maximum.accumulate(last, axis=0, out=last)
    nxt = np.where(occ, idx, np.inf)[::-1]
    np.minimum.accumulate(nxt, axis=0, out=nxt)
    nxt = nxt[::-1]
    return np.minimum(idx - last, nxt - idx)


def _envelope_rows(f: np.ndarray) -> np.ndarray:
    """Squared distances ``min_k f[r, k] + (q - k)^2`` for every row r and column q.

    The lower envelope of the parabolas ``f_k + (q - k)^2`` (Felzenszwalb and Huttenlocher),
    all rows together, the columns in turn. ``f`` holds integers as floats; a column is either
    finite in every row or inf in every row (it comes from :func:`_column_distance`). The
    values returned are sums of integers, hence exact.
    """
    nr, n = f.shape
    out = np.full((nr, n), np.inf)
    cols = np.nonzero(np.isfinite(f[0]))[0]
    if cols.size == 0:
        return out
    rows = np.arange(nr)
    qq = np.arange(n, dtype=np.float64)
    af = np.ascontiguousarray((f + qq * qq).T)  # f_k + k^2, one column per row of af
    m = cols.size
    base = rows * m  # flat index of each row's stack bottom
    vs = np.zeros(nr * m, dtype=np.int64)  # stacks of each row's parabolas (flat)
    avs = np.zeros(nr * m)
    zs = np.full(nr * m, -np.inf)  # where each parabola's range starts
    q0 = int(cols[0])
    vs[base] = q0
    avs[base] = af[q0]
    top = base.copy()  # flat index of each row's top parabola
    vtop = np.full(nr, float(q0))
    atop = af[q0].copy()
    ztop = np.full(nr, -np.inf)
    for q in cols[1:].tolist():
        gq = af[q]
        s = (gq - atop) / (2.0 * (q - vtop))
        p = np.flatnonzero(s <= ztop)
        while p.size:
            t = top[p] - 1  # the parabola under the top one becomes the top
            top[p] = t
            vt = vs[t]
            at = avs[t]
            zt = zs[t]
            vtop[p] = vt
            atop[p] = at
            ztop[p] = zt
            sp = (gq[p] - at) / (2.0 * (q - vt))
            s[p] = sp
            p = p[sp <= zt]
        top += 1
        vs[top] = q
        avs[top] = gq
        zs[top] = s
        vtop.fill(q)
        atop = gq
        ztop = s
    cnt = top - base + 1
    vs = vs.reshape(nr, m)
    zs = zs.reshape(nr, m)
    # read out: the parabola of q is the last one whose range starts before q
    zl = np.where(np.arange(m)[None, :] < cnt[:, None], zs, np.inf)[:, 1:]
    zl = np.minimum(np.maximum(zl, -1.0), n + 1.0)
    span = n + 3.0
    off = rows[:, None] * span
    pos = np.searchsorted((zl + off).ravel(), (qq[None, :] + off).ravel(), side="left")
    pos = pos.reshape(nr, n) - rows[:, None] * (m - 1)
    vk = vs[rows[:, None], pos]
    return (qq[None, :] - vk) ** 2 + f[rows[:, None], vk]


def distance_transform(occ: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (cells) from every cell of a 2-D grid to the nearest True cell.

    The same values as ``scipy.ndimage.distance_transform_edt(~occ)`` (each the square root of
    the same integer); ``inf`` everywhere when no cell is True. Done in numpy until the
    process has spent :data:`SCIPY_IMPORT_SECONDS` on it (or for a grid that alone would take
    longer), then by scipy, which is then imported once (see the module's constants).
    """
    global _numpy_seconds
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"distance_transform: occ must be 2-D, got shape {occ.shape}")
    if not occ.any():
        return np.full(occ.shape, np.inf)
    guess = occ.size * NUMPY_SECONDS_PER_CELL
    if _scipy_loaded("scipy.ndimage") or _numpy_seconds + guess > SCIPY_IMPORT_SECONDS:
        try:
            from scipy import ndimage
        except ImportError:  # pragma: no cover - scipy is a dependency; stay correct without
            pass
        else:
            return ndimage.distance_transform_edt(~occ)
    t0 = time.perf_counter()
    out = _distance_transform_numpy(occ)
    _numpy_seconds += time.perf_counter() - t0
    return out


def _distance_transform_numpy(occ: np.ndarray) -> np.ndarray:
    """:func:`distance_transform` in numpy: column distances, then the rows' envelopes."""
    # the envelope loops over the second axis: make it the shorter one
    flip = occ.shape[1] > occ.shape[0]
    grid = occ.T if flip else occ
    g = _column_distance(np.ascontiguousarray(grid))
    d2 = _envelope_rows(g * g)
    d = np.sqrt(d2)
    return np.ascontiguousarray(d.T if flip else d)


def grid_distances(free: np.ndarray, source: tuple[int, int], step: float) -> np.ndarray:
    """Shortest distances on the 8-connected grid of ``free`` cells from ``source`` (row, col).

    Edges join free neighbours, of length ``step`` (sideways) or ``step * sqrt(2)``
    (diagonal); cells not reached (or not free) get ``inf``. The source counts as free.
    Label-correcting in waves: every cell improved in one wave relaxes its neighbours in the
    next, so each distance is the float sum of the edge weights along a least path, as in
    Dijkstra's algorithm (whose scipy implementation does it once scipy is loaded anyway).
    """
    free = np.asarray(free, dtype=bool)
    ny, nx = free.shape
    r0, c0 = int(source[0]), int(source[1])
    if not (0 <= r0 < ny and 0 <= c0 < nx):
        raise ValueError(f"grid_distances: source {source} outside the grid {free.shape}")
    if _scipy_loaded("scipy.ndimage") or _scipy_loaded("scipy.sparse.csgraph"):
        return _grid_distances_scipy(free, (r0, c0), step)
    w = nx + 2
    pad = np.zeros((ny + 2, w), dtype=bool)
    pad[1:-1, 1:-1] = free
    src = (r0 + 1) * w + (c0 + 1)
    flat_free = pad.ravel()
    flat_free[src] = True
    dist = np.full(flat_free.size, np.inf)
    dist[src] = 0.0
    diag = step * math.sqrt(2.0)
    moves = [(1, step), (-1, step), (w, step), (-w, step)]
    moves += [(w + 1, diag), (w - 1, diag), (-w + 1, diag), (-w - 1, diag)]
    front = np.array([src], dtype=np.int64)
    while front.size:
        df = dist[front]
        cand_i, cand_d = [], []
        for off, wt in moves:
            nb = front + off
            ok = flat_free[nb]
            nb = nb[ok]
            nd = df[ok] + wt
            better = nd < dist[nb]
            cand_i.append(nb[better])
            cand_d.append(nd[better])
        ci = np.concatenate(cand_i)
        if ci.size == 0:
            break
        cd = np.concatenate(cand_d)
        np.minimum.at(dist, ci, cd)
        front = unique(ci)
    return dist.reshape(ny + 2, w)[1:-1, 1:-1].copy()


def _grid_distances_scipy(free: np.ndarray, source: tuple[int, int], step: float) -> np.ndarray:
    """:func:`grid_distances` by ``scipy.sparse.csgraph.dijkstra`` (the same numbers)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    ny, nx = free.shape
    free = free.copy()
    free[source] = True
    idx = np.arange(nx * ny).reshape(ny, nx)
    rows, cols, wts = [], [], []
    for dj, di in ((0, 1), (1, 0), (1, 1), (1, -1)):
        sa = (slice(max(0, -dj), ny - max(0, dj)), slice(max(0, -di), nx - max(0, di)))
        sb = (slice(max(0, dj), ny - max(0, -dj)), slice(max(0, di), nx - max(0, -di)))
        m = free[sa] & free[sb]
        rows.append(idx[sa][m])
        cols.append(idx[sb][m])
        wts.append(np.full(int(m.sum()), step * math.hypot(dj, di)))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    w = np.concatenate(wts)
    graph = coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
        shape=(nx * ny, nx * ny),
    ).tocsr()
    return dijkstra(graph, directed=True, indices=int(idx[source])).reshape(ny, nx)
