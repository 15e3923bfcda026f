"""The package's exceptions: one base, :class:`DncMpcError`, and a class per kind of failure.

Each also derives from the built-in exception that callers caught before the hierarchy existed
(``ValueError`` for bad input, ``RuntimeError`` for a failed computation), so ``except
ValueError`` keeps working. Every message names the field, topic, file or quantity at fault.

==========================  ==============  ====================================================
class                       also a          raised for
==========================  ==============  ====================================================
:class:`ConfigError`        ``ValueError``  a params, controller, vehicle or scenario file field
:class:`ModelError`         ``ValueError``  a badly defined model, cost, constraint or argument
:class:`MessageError`       ``ValueError``  a ROS message or serialized payload that is unusable
:class:`RecordingError`     ``ValueError``  a bag or storage file that cannot be read or repaired
:class:`DesignError`        ``RuntimeError`` a terminal design that failed or was refused
:class:`SolverError`        ``RuntimeError`` a QP that could not be set up or solved
:class:`SimulationError`    ``RuntimeError`` the plant, its steady state or the simulator's order
:class:`RunError`           ``RuntimeError`` a run of the processes that failed (a child died)
:class:`BadInput`           ``ValueError``  a command's argument or input file (a
                                            :class:`ConfigError`: one line on stderr, exit 2)
==========================  ==============  ====================================================
"""
from __future__ import annotations


class DncMpcError(Exception):
    """Base of every exception this package raises on purpose."""


class _FieldError(DncMpcError, ValueError):
    """Bad input that names its field: ``Error(field, message)`` or ``Error(message)``.

    Attributes:
        field: the offending field, e.g. ``'Q[1]'``, ``'rho[2]'``, ``'u_max'`` (None when the
            message alone names it).
    """

    def __init__(self, *args: object):
        if len(args) == 2 and isinstance(args[0], str):
            self.field: str | None = args[0]
            super().__init__(f'{args[0]}: {args[1]}')
        else:
            self.field = None
            super().__init__(*args)


class ConfigError(_FieldError):
    """A configuration (params file, controller, vehicle or scenario YAML) with a missing field
    or an inadmissible value."""


class ModelError(_FieldError):
    """A badly defined distributed model, cost, constraint set or argument of the core."""


class MessageError(DncMpcError, ValueError):
    """A message that cannot be used (malformed bytes, non-finite or implausible values); the
    text names the topic and the field."""


class RecordingError(DncMpcError, ValueError):
    """A bag, or a storage file in it, that cannot be read, scanned or repaired; the message
    names the path."""


class DesignError(DncMpcError, RuntimeError):
    """A terminal design (weights, gains or sets) that failed, or whose certificate failed."""


class SolverError(DncMpcError, RuntimeError):
    """A QP that could not be set up or solved."""


class SimulationError(DncMpcError, RuntimeError):
    """The plant was given a bad input or its integrator failed, no steady state was found, or
    the simulator was used out of order."""


class RunError(DncMpcError, RuntimeError):
    """A run of the processes (``dnc-mpc run``) that failed: a child died or its recording is
    short; the message names why and the log to read."""


class BadInput(ConfigError):
    """A bad argument or input file of a command: one line on stderr, exit code 2."""
