"""Error types of the engine.

Every error the engine raises on purpose derives from :class:`EngineError`, itself a
``ValueError``, so callers can catch one type. Messages name the field, what was
expected and what was found.

Bad input is always a :class:`ScenarioError` naming the field (``engine._validate`` checks every
matrix and weight matrix). The graph analysis raises its subclass :class:`GraphError`, the SARE
solver its subclass :class:`SareInputError` (also a :class:`SareError`), so that callers catching
those keep working; :class:`SareError` itself, without a field, means the equation has no usable
solution.
"""

from __future__ import annotations


class EngineError(ValueError):
    """Base class of every error raised on purpose by the engine."""


class ScenarioError(EngineError):
    """A scenario field is missing, malformed or out of range.

    ``field`` names the offending field (e.g. ``"dt"`` or ``"A"``), so a user interface can
    attach the message to the right control.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        self.reason = message
        super().__init__(f"`{field}`: {message}")


class SareError(EngineError):
    """The stochastic algebraic Riccati equation has no usable solution.

    Raised when (A, B, C) is not mean-square stabilizable, or when a solver fails to reach a
    symmetric positive definite solution with a small residual. Malformed solver input is the
    subclass :class:`SareInputError`.
    """


class SareInputError(ScenarioError, SareError):
    """An argument of the SARE solver (a matrix, ``method``, ``tol``, ``max_iter``) is malformed;
    ``field`` names it."""


class GraphError(ScenarioError):
    """The weight matrix or graph given as the communication topology (``field`` ``"W"``), or an
    argument of a graph generator (``"n"``, ``"p"``, ...), is invalid."""


class BudgetError(EngineError):
    """A run needs more work than the budget it was given allows.

    ``work`` is what the run needs and ``budget`` what is allowed, both in agent-path-steps
    (agents × paths × steps); the message says what would fit.
    """

    def __init__(self, work: float, budget: float, message: str):
        self.work = work
        self.budget = budget
        super().__init__(message)
