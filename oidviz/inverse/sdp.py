"""The exact inverse LQR as semidefinite programs (Eq 9–12), built once per shape with
cvxpy parameters (DPP) and re-solved with new data; Clarabel solves them."""

from __future__ import annotations

import threading
import time
import warnings

import cvxpy as cp
import numpy as np

from oidviz.inverse.result import _EPS, OBJECTIVES


class InverseLQRProblem:
    """The exact inverse-LQR LMIs for one (n, p, objective), built once and re-solved.

    Parameters are A (n×n), B (n×p), K (p×n) and BK = B K (n×n; a separate parameter
    keeps every product parameter × variable, as DPP requires).
    """

    def __init__(self, n: int, p: int, objective: str = "max_diagonal", detectability: bool = True):
        if objective not in OBJECTIVES:
            raise ValueError(f"objective: unknown '{objective}'; choose one of {OBJECTIVES}")
        self.n, self.p, self.objective = n, p, objective
        self.A = cp.Parameter((n, n), name="A")
        self.B = cp.Parameter((n, p), name="B")
        self.K = cp.Parameter((p, n), name="K")
        self.BK = cp.Parameter((n, n), name="BK")
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.Q = cp.Variable((n, n), symmetric=True, name="Q")
        self.R = cp.Variable((p, p), symmetric=True, name="R")
        In, Ip = np.eye(n), np.eye(p)
        cons = [
            self.P >> 0,
            self.Q >> 0,
            self.A.T @ self.P + self.P @ self.A - self.P @ self.BK + self.Q == 0,  # Eq 9 with 10
            self.B.T @ self.P == self.R @ self.K,  # Eq 10
        ]
        if detectability:  # Eq 11
            self.P1 = cp.Variable((n, n), symmetric=True, name="P1")
            cons += [
                self.P1 >> _EPS * In,
                self.A.T @ self.P1 + self.P1 @ self.A - self.Q << -_EPS * In,
            ]
        if objective == "max_diagonal":
            cons += [self.R >> _EPS * Ip, cp.trace(self.R) == p]
            off_q = self.Q - cp.diag(cp.diag(self.Q))
            obj = cp.sigma_max(off_q)
            if p > 1:
                obj = obj + cp.sigma_max(self.R - cp.diag(cp.diag(self.R)))
        else:
            self.alpha = cp.Variable(name="alpha")
            cons += [
                self.Q >> In,
                self.R >> Ip,
                self.Q << self.alpha * In,
                self.R << self.alpha * Ip,
            ]
            obj = self.alpha
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        assert self.problem.is_dpp()
        self.lock = threading.Lock()

    def solve(self, A: np.ndarray, B: np.ndarray, K: np.ndarray) -> tuple[str, dict, tuple | None]:
        """Solve for (A, B, K); returns (cvxpy status, stats, (P, Q, R) or None).

        Each solve is cold (no warm start from the previous parameters), so the answer
        does not depend on what was solved before; thread-safe.

        Parameters
        ----------
        A : ndarray, shape (n, n)
            Open-loop state matrix.
        B : ndarray, shape (n, p)
            Input matrix.
        K : ndarray, shape (p, n)
            The gain of ``u = −K x`` whose weights are sought.

        Returns
        -------
        status : str
            cvxpy's status (``"optimal"``, ``"optimal_inaccurate"``, ``"infeasible"``,
            ...) or ``"solver_error: <message>"``.
        stats : dict
            ``solver``, ``status``, ``wall_time_s``, ``solve_time_s``, ``setup_time_s``
            (s) and ``iterations``.
        solution : tuple of ndarray or None
            Copies of (P (n, n), Q (n, n), R (p, p)) when the status is optimal or
            optimal-inaccurate, else None.
        """
        return _solve_dpp(self, A, B, K, (self.P, self.Q, self.R))


class _CrossTermProblem:
    """Priess et al. 2015's relaxation with cross term S, minimising ‖S‖_F."""

    def __init__(self, n: int, p: int):
        self.A = cp.Parameter((n, n), name="A")
        self.B = cp.Parameter((n, p), name="B")
        self.K = cp.Parameter((p, n), name="K")
        self.BK = cp.Parameter((n, n), name="BK")
        self.P = cp.Variable((n, n), symmetric=True)
        self.Q = cp.Variable((n, n), symmetric=True)
        self.R = cp.Variable((p, p), symmetric=True)
        self.S = cp.Variable((n, p))
        W = cp.bmat([[self.Q, self.S], [self.S.T, self.R]])
        cons = [
            self.P >> 0,
            self.B.T @ self.P + self.S.T - self.R @ self.K == 0,
            self.A.T @ self.P + self.P @ self.A - self.P @ self.BK - self.S @ self.K + self.Q == 0,
            W >> _EPS * np.eye(n + p),
            cp.trace(self.R) == p,
        ]
        self.problem = cp.Problem(cp.Minimize(cp.norm(self.S, "fro")), cons)
        assert self.problem.is_dpp()
        self.lock = threading.Lock()

    def solve(self, A, B, K):
        """Solve for (A, B, K); returns (cvxpy status, stats, (Q, R, S) or None)."""
        return _solve_dpp(self, A, B, K, (self.Q, self.R, self.S))


def _solve_dpp(prob, A, B, K, outputs) -> tuple[str, dict, tuple | None]:
    """Set the parameters of a built problem, re-solve it with Clarabel, copy ``outputs``."""
    with prob.lock:
        prob.A.value, prob.B.value, prob.K.value = A, B, K
        prob.BK.value = B @ K
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": the status says so and every
                # candidate is verified by a forward LQR solve.
                warnings.simplefilter("ignore", UserWarning)
                # warm_start=False: otherwise cvxpy (≥ 1.6) updates the Clarabel solver it
                # built on the first solve in place with the new data, and the answer then
                # depends on which (A, B, K) the problem was first solved for (weights
                # moved by up to 0.3 of 1 on an insect crop, tests/test_inverse.py); an
                # analysis must not depend on history.
                prob.problem.solve(solver=cp.CLARABEL, warm_start=False)
            status = prob.problem.status
        except cp.error.SolverError as exc:
            status = f"solver_error: {exc}"
        stats = _stats(prob.problem, time.perf_counter() - t0, status)
        ok = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and outputs[0].value is not None
        return status, stats, (tuple(v.value.copy() for v in outputs) if ok else None)


def _stats(problem: cp.Problem, wall: float, status: str) -> dict:
    st = problem.solver_stats
    return {
        "solver": getattr(st, "solver_name", "CLARABEL") if st else "CLARABEL",
        "status": status,
        "wall_time_s": wall,
        "solve_time_s": getattr(st, "solve_time", None) if st else None,
        "setup_time_s": getattr(st, "setup_time", None) if st else None,
        "iterations": getattr(st, "num_iters", None) if st else None,
    }


class ProblemCache:
    """The built problems, one per (kind, n, p, objective, detectability); thread-safe.

    Building a problem (cvxpy's canonicalisation) takes ~0.1–0.5 s; re-solving a built
    one with new parameters takes milliseconds (each solve is cold: ``warm_start=False``).
    """

    def __init__(self):
        self._problems: dict[tuple, object] = {}
        self._lock = threading.Lock()

    def get(
        self, kind: str, n: int, p: int, objective: str = "", detectability: bool = True
    ) -> InverseLQRProblem | _CrossTermProblem:
        """The problem for these shapes, built on first use (``kind``: exact or cross).

        Parameters
        ----------
        kind : {"exact", "cross"}
            ``"exact"``: the LMIs of Faruque et al. 2018 Eq 9–12
            (:class:`InverseLQRProblem`); any other value: Priess et al. 2015's
            relaxation with a cross term S.
        n : int
            Number of states.
        p : int
            Number of inputs.
        objective : {"max_diagonal", "condition"}
            Objective of the exact problem (ignored for the cross-term problem, but part
            of the cache key).
        detectability : bool
            Include Eq 11 in the exact problem.

        Returns
        -------
        InverseLQRProblem or _CrossTermProblem
            The built problem, shared by every caller asking for the same key.
        """
        key = (kind, n, p, objective, detectability)
        with self._lock:
            prob = self._problems.get(key)
            if prob is None:
                prob = (
                    InverseLQRProblem(n, p, objective, detectability)
                    if kind == "exact"
                    else _CrossTermProblem(n, p)
                )
                self._problems[key] = prob
        return prob

    def clear(self) -> None:
        """Forget every built problem (the next solve of each shape builds it again)."""
        with self._lock:
            self._problems.clear()


#: The process's problems: :func:`oidviz.inverse.inverse_lqr` solves with these.
PROBLEMS = ProblemCache()


def _problem(kind: str, n: int, p: int, objective: str = "", detectability: bool = True):
    return PROBLEMS.get(kind, n, p, objective, detectability)
