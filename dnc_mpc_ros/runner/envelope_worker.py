"""A worker process of :func:`dnc_mpc_ros.runner.envelope_design.design_envelope`: designs
grid points one after another (the vehicle model built once), stopped by its parent when a
point takes too long.

Started as ``python -m dnc_mpc_ros.runner.envelope_worker INIT`` (``INIT``: JSON
with ``vehicle_path``, ``config``, ``cache_dir``, ``torque_margin``); it reads one JSON line
``{"V": .., "delta": .., "Ts": ..}`` per point from stdin and answers each with one line
``RESULT_PREFIX + json(point)`` on stdout (anything else a library prints there is not a
result). A fresh interpreter, not a fork: a fork of a process whose BLAS or SDP threads
ran can deadlock in the child.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path



def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    init = json.loads(argv[0])
    from vehicle_sim.model import TwoTrackModel
    from vehicle_sim.parameters import load_vehicle_parameters

    from dnc_mpc_ros.runner.envelope_design import RESULT_PREFIX, design_point
    from dnc_mpc_ros.vehicle_control.controller import ControllerConfig
    from dnc_mpc_ros.vehicle_control.envelope import REFUSED

    model = TwoTrackModel(load_vehicle_parameters(init.get('vehicle_path')))
    cfg = ControllerConfig.from_mapping(init['config'], label='envelope: controller')
    cache_dir = Path(init['cache_dir'])
    margin = float(init['torque_margin'])
    print(RESULT_PREFIX + json.dumps({'ready': True}), flush=True)
    for line in sys.stdin:
        job = json.loads(line)
        try:
            point, _ = design_point(model, cfg, job['V'], job['delta'], job['Ts'], cache_dir,
                                    margin)
            out = point.to_dict()
        except Exception as exc:  # noqa: BLE001 - reported as the point's refusal
            out = {'V': job['V'], 'delta': job['delta'], 'status': REFUSED,
                   'reason': f'{type(exc).__name__}: {exc}'}
        print(RESULT_PREFIX + json.dumps(out), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
