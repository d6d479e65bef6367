"""SymOpt's balance test (its acceptance after the contact rule): the least friction at which a grasp's contacts
can hold each other in equilibrium (:func:`balance_friction`, linear programs), over the machine's cores
(:func:`balance_frictions`).

numpy, scipy and highspy (HiGHS, the solver behind scipy's ``linprog``, used directly) only, no torch: the pool's
spawned processes import this module (and what it imports) to run their shares; with torch (through
:mod:`dhagrasp_warp.metrics`, where these lived) a process took 7-10 s to be ready on the 2-core development
machine under load, with this module and scipy 2 s (2026-12-24), and SymOpt starts one a core beside its GPU work.
Re-exported by :mod:`dhagrasp_warp.metrics`, with the paper's metrics.
"""

from __future__ import annotations

from functools import partial

import numpy as np


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents u, v (K, 3) with (u, v, n) right-handed: u = n x a / |n x a| where a is e_x,
    or e_y when |n_x| > 0.9."""
    n = np.asarray(normals, dtype=np.float64)
    a = np.zeros_like(n)
    a[np.abs(n[:, 0]) <= 0.9, 0] = 1.0
    a[np.abs(n[:, 0]) > 0.9, 1] = 1.0
    u = np.cross(n, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


BALANCE_MAX_MU = 3.0   # balance_friction searches [0, BALANCE_MAX_MU]: the validation sweep's highest friction


_COS8 = np.cos(np.pi / 8)
_EDGES = 2.0 * np.pi * np.arange(8) / 8   # the friction pyramid's 8 edge directions in the tangent plane


def balance_program(points: np.ndarray, normals: np.ndarray, u: np.ndarray, v: np.ndarray, mu: float,
                    min_share: float) -> dict:
    """The linear program of :func:`balance_friction` at friction ``mu``, as ``scipy.optimize.linprog``'s keyword
    arguments: contact forces f_k = w_k n_k + a_k u_k + b_k v_k (variables w, a, b of each contact in turn) with
    sum f_k = 0, sum p_k x f_k = 0, w_k >= min_share, sum w_k = K, and (a_k, b_k) in the 8-sided polygon inscribed
    in the circle of radius mu w_k (friction pyramid, as :func:`~dhagrasp_warp.metrics.friction_cone_wrenches`'
    edges): rows 8k..8k+7 of ``A_ub`` are contact k's edges, ``-mu cos(pi/8)`` in its w column."""
    K = len(points)
    basis = np.stack((normals, u, v), 1)                       # (K, 3 [w, a, b], 3)
    eq = np.zeros((7, 3 * K))
    eq[:3] = basis.reshape(-1, 3).T                            # net force
    eq[3:6] = np.cross(np.repeat(points, 3, 0), basis.reshape(-1, 3)).T   # net torque (any reference: no net force)
    eq[6, 0::3] = 1.0                                          # sum w = K fixes the scale
    ub = np.zeros((8 * K, 3 * K))                              # a cos t + b sin t <= mu cos(pi / 8) w
    for k in range(K):
        ub[8 * k:8 * k + 8, 3 * k] = -mu * _COS8
        ub[8 * k:8 * k + 8, 3 * k + 1] = np.cos(_EDGES)
        ub[8 * k:8 * k + 8, 3 * k + 2] = np.sin(_EDGES)
    bounds = [(min_share, None) if j % 3 == 0 else (None, None) for j in range(3 * K)]
    return dict(c=np.zeros(3 * K), A_ub=ub, b_ub=np.zeros(8 * K), A_eq=eq, b_eq=np.r_[np.zeros(6), K], bounds=bounds)


def _friction_cells(K: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of the entries of :func:`balance_program`'s ``A_ub`` that hold ``-mu cos(pi/8)``: each edge
    row's w column."""
    rows = np.arange(8 * K)
    return rows, 3 * (rows // 8)


def _linprog_feasible(program: dict, mu: float) -> bool:
    """Whether ``program`` (:func:`balance_program`) has a solution at friction ``mu``: scipy's ``linprog`` (HiGHS),
    a fresh solve each call (the reference of :class:`_HighsProgram`; ``balance_friction(solver="linprog")``)."""
    from scipy.optimize import linprog

    ub = program["A_ub"].copy()
    ub[_friction_cells(len(program["c"]) // 3)] = -mu * _COS8
    return linprog(**dict(program, A_ub=ub), method="highs").status == 0


class _HighsProgram:
    """One contact set's :func:`balance_program` as a HiGHS model (``highspy``), made once: each call changes the
    friction's coefficients in place and solves again from the last basis, which spares the setup of a fresh
    solve per friction (about four fifths of a program's time through ``linprog``; bench_balance.py)."""

    def __init__(self, program: dict):
        import highspy
        from scipy.sparse import csc_matrix

        self.optimal = highspy.HighsModelStatus.kOptimal   # a program with a solution (its cost is 0)
        inf = highspy.kHighsInf
        K = len(program["c"]) // 3
        a = csc_matrix(np.vstack((program["A_eq"], program["A_ub"])))
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = 3 * K, a.shape[0]
        lp.col_cost_ = program["c"]
        lp.col_lower_ = np.array([-inf if lo is None else lo for lo, _ in program["bounds"]], np.float64)
        lp.col_upper_ = np.array([inf if hi is None else hi for _, hi in program["bounds"]], np.float64)
        lp.row_lower_ = np.r_[program["b_eq"], np.full(len(program["b_ub"]), -inf)]
        lp.row_upper_ = np.r_[program["b_eq"], program["b_ub"]]
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = a.indptr, a.indices, a.data
        self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        self.h.passModel(lp)
        rows, cols = _friction_cells(K)
        self.cells = [(int(r), int(c)) for r, c in zip(len(program["A_eq"]) + rows, cols)]   # rows below A_eq's

    def __call__(self, mu: float) -> bool:
        for r, c in self.cells:
            self.h.changeCoeff(r, c, -mu * _COS8)
        self.h.run()
        return self.h.getModelStatus() == self.optimal


def balance_friction(points, normals, min_share: float = 0.2, tolerance: float = 1e-2,
                     upper: float = BALANCE_MAX_MU, solver: str = "highs") -> float:
    """The least friction coefficient mu at which contacts at ``points`` (K, 3) with unit inward ``normals``
    (K, 3) can push on the object in equilibrium with no external load: every contact pushes (normal force
    at least ``min_share`` of their mean) and each force stays in its friction pyramid of coefficient mu.
    A squeeze presses every contact link into the object, so a grasp whose contacts cannot balance each
    other at the friction it meets squeezes the object out. Bisection to ``tolerance`` over [0, ``upper``]
    (one linear program a step); ``inf`` when fewer than two contacts or no balance even at ``upper``, so
    a test against a threshold costs one program when it fails (``upper`` = the threshold). ``solver``: "highs", one
    HiGHS model changed in place between the programs (:class:`_HighsProgram`), or "linprog", scipy's ``linprog``
    afresh for each (the reference; the same values, tests/test_metrics.py)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return float("inf")
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    p = p - p.mean(0)
    p = p / max(float(np.abs(p).max()), 1e-12)                 # torque rows of the force rows' size
    u, v = tangent_basis(n)
    program = balance_program(p, n, u, v, upper, min_share)
    if solver == "highs":
        balanced = _HighsProgram(program)
    elif solver == "linprog":
        balanced = partial(_linprog_feasible, program)
    else:
        raise ValueError(f"solver must be 'highs' or 'linprog', got {solver!r}")
    if not balanced(upper):
        return float("inf")
    lo, hi = 0.0, upper
    if balanced(0.0):
        return 0.0
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if balanced(mid) else (mid, hi)
    return hi


PARALLEL_BALANCE = 64   # balance_frictions: at least this many contact sets a worker before a pool is made
WARM_BALANCE = 8        # ... and before a pool already made is used (sending a share costs about a millisecond)


def _balance_ready() -> None:
    import highspy  # noqa: F401  (a worker's first program would import them)
    from scipy.sparse import csc_matrix  # noqa: F401


def warm_balance_pool(workers: int) -> None:
    """Start the processes of :func:`balance_frictions` over ``workers`` now (:func:`~dhagrasp_warp.pool.warm_pool`),
    each importing the linear programs' solver, so that they are ready when the first contact sets come."""
    from .pool import warm_pool

    warm_pool(workers, _balance_ready)


def _balance_share(contacts: list, min_share: float, upper: float) -> list[float]:
    return [balance_friction(p, n, min_share, upper=upper) for p, n in contacts]


def balance_frictions(contacts: list, min_share: float = 0.2, upper: float = BALANCE_MAX_MU,
                      workers: int | None = None) -> list[float]:
    """:func:`balance_friction` of every (points, normals) of ``contacts``, over ``workers`` processes
    (default: every core; :mod:`dhagrasp_warp.pool`) once there are at least :data:`PARALLEL_BALANCE` sets a
    worker (:data:`WARM_BALANCE` once the pool is made, e.g. by :func:`~dhagrasp_warp.pool.warm_pool`), else here.
    Each set is its own linear programs, so the values do not depend on ``workers``.
    The pool is the one of ``workers`` processes whatever the share count, so that a run whose objects give
    different counts spawns its processes once (spawning one imports numpy, scipy and torch: seconds)."""
    from .pool import contiguous_shares, pool_ready, process_pool, usable_cores

    cap = workers or usable_cores()
    k = min(cap, len(contacts) // (WARM_BALANCE if pool_ready(cap) else PARALLEL_BALANCE))
    if k <= 1:
        return _balance_share(contacts, min_share, upper)
    pool = process_pool(cap)
    jobs = [pool.submit(_balance_share, contacts[a:b], min_share, upper) for a, b in contiguous_shares(len(contacts), k)]
    return [mu for j in jobs for mu in j.result()]
