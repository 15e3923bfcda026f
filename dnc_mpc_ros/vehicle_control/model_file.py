"""The linear model a controller must be given, as a file: ``dnc-mpc run`` writes the model
it designed on (``expected_model.npz``) and passes it to every controller (parameter
``expected_model``), which refuses a published model that differs from it.

The file is a NumPy ``.npz`` with the arrays ``A_d``, ``B_d``, ``x_ss``, ``u_ss`` and ``Ts``
(a 0-d array); the doubles are stored exactly, as they are published.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from dnc_mpc_ros.vehicle_control.controller import LinearModelData

_FIELDS = ('A_d', 'B_d', 'x_ss', 'u_ss', 'Ts')


def save_linear_model(lm: LinearModelData, path: str | Path) -> Path:
    """Write ``lm`` to ``path`` (``.npz``); the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'wb') as fh:
        np.savez(fh, A_d=lm.A_d, B_d=lm.B_d, x_ss=lm.x_ss, u_ss=lm.u_ss,
                 Ts=np.array(float(lm.Ts)))
    return path


def load_linear_model(path: str | Path, label: str = 'expected_model') -> LinearModelData:
    """The model stored at ``path``; ValueError naming ``label`` and the file otherwise."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [f for f in _FIELDS if f not in data.files]
            if missing:
                raise ValueError(f'no {", ".join(missing)}')
            lm = LinearModelData(A_d=np.array(data['A_d'], dtype=float),
                                 B_d=np.array(data['B_d'], dtype=float),
                                 x_ss=np.array(data['x_ss'], dtype=float),
                                 u_ss=np.array(data['u_ss'], dtype=float),
                                 Ts=float(data['Ts']))
        lm.validate()
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f'{label}: {path} is not a linear model file: {exc}') from None
    return lm


def model_differences(expected: LinearModelData, got: LinearModelData) -> list[str]:
    """What differs between two models: one line per array (``B_d: 3 entries differ, the
    largest by 1.2e+03 at (2, 1)``); empty when they hold exactly the same numbers."""
    out = []
    for name in _FIELDS:
        a = np.atleast_1d(np.asarray(getattr(expected, name), dtype=float))
        b = np.atleast_1d(np.asarray(getattr(got, name), dtype=float))
        if a.shape != b.shape:
            out.append(f'{name}: shape {b.shape}, expected {a.shape}')
            continue
        diff = np.abs(a - b)
        n = int(np.count_nonzero(a != b))
        if n:
            at = tuple(int(i) for i in np.unravel_index(int(np.argmax(diff)), a.shape))
            where = at if a.ndim > 1 else at[0]
            out.append(f'{name}: {n} entr{"y differs" if n == 1 else "ies differ"}, the '
                       f'largest by {float(diff.max()):.3g} at {where}')
    return out
