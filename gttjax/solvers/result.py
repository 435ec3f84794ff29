"""The result object every gttjax solve returns."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConvergenceError


class ConvergenceWarning(UserWarning):
    """A solver stopped without meeting its stopping rule."""


@dataclass
class SolveResult:
    """Vertices and a report of one solve.

    Attributes
    ----------
    vertices : (n, 3) float64
        The solved unknown vertices (mesh order of the unknowns).
    method : str
        Which model and solver produced them (e.g. ``"mve/gauss-newton"``).
    converged : bool
        Whether the stopping rule was met.
    reason : str
        Why the solver stopped (``"step"``, ``"energy"``, ``"gradient"``, ``"exact"``,
        ``"max_iterations"``, ``"line_search"``; not converged: ``"stalled"``, ``"unconfirmed"``,
        ``"crawling"`` (the ``crawl`` option of :func:`gttjax.models.solve_mve`),
        :mod:`gttjax.solvers.gauss_newton`; ...).
    iterations : int
        Outer iterations (Gauss-Newton steps, NCC re-aimings; 1 for a linear solve).
    history : dict of lists
        Per iterate (the initial guess first): ``energy`` (J), ``reconstruction`` (R(V)),
        ``constraint`` (λ g(V)), and where defined ``step`` (relative step), ``cg_iterations``,
        ``alpha`` (line-search step) and, per Gauss-Newton move, ``factorizations`` (the
        preconditioner refreshes its linear solves made; a solve stopped by its iteration
        limit may have made more, for a step it did not take), ``careful`` and ``stiffened_faces``
        (a careful step on the fold barrier: :mod:`gttjax.solvers.gauss_newton`).
    timings : dict
        Seconds: ``setup`` (preprocessing, factorisations), ``compile`` (XLA compilation),
        ``solve`` (the iterations), ``total``.
    """

    vertices: np.ndarray
    method: str
    converged: bool
    reason: str
    iterations: int
    history: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def energy(self) -> float:
        return float(self.history["energy"][-1])

    @property
    def result(self):
        """The outcome as an ``optimistix.RESULTS`` code, as the optimistix-based solves report
        it (:class:`gttjax.differentiable.SolveInfo`): ``successful`` when converged,
        ``nonlinear_max_steps_reached`` (out of iterations), ``nonfinite`` (a non-finite energy),
        ``nonlinear_divergence`` (no decrease found: the line search failed, or the solver
        broke down)."""
        import optimistix as optx

        if self.converged:
            return optx.RESULTS.successful
        return {"max_iterations": optx.RESULTS.nonlinear_max_steps_reached,
                "non_finite": optx.RESULTS.nonfinite}.get(self.reason, optx.RESULTS.nonlinear_divergence)

    def raise_if_not_converged(self) -> "SolveResult":
        if not self.converged:
            raise ConvergenceError(f"{self.method} did not converge: {self.reason}")
        return self

    def warn_if_not_converged(self) -> "SolveResult":
        if not self.converged:
            warnings.warn(
                f"{self.method} stopped without converging ({self.reason}) after "
                f"{self.iterations} iterations",
                ConvergenceWarning,
                stacklevel=3,
            )
        return self
