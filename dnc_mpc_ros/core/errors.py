"""Exceptions of the core. Each names the field or quantity that is wrong."""


class ModelError(ValueError):
    """A badly defined distributed model, cost or constraint set.

    Attributes:
        field: the name of the offending field, e.g. ``'Q[1]'`` or ``'rho[2]'``.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f'{field}: {message}')


class DesignError(RuntimeError):
    """A terminal design (weights, gains or sets) that failed, or whose certificate failed."""


class SolverError(RuntimeError):
    """A QP that could not be set up."""
