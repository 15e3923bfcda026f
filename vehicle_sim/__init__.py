"""vehicle_sim: the plant side of dnc_mpc_ros (paper Section 6.2), without rclpy.

* :mod:`vehicle_sim.parameters` -- ``config/vehicle.yaml`` into :class:`VehicleParameters`;
* :mod:`vehicle_sim.model` -- the CasADi two-track model ``f(x, u, p)`` (Velenis et al. 2011);
* :mod:`vehicle_sim.steady_state` -- the minimum-norm-torque cornering equilibrium;
* :mod:`vehicle_sim.linearize` -- Jacobians and the exact zero-order-hold discretization;
* :mod:`vehicle_sim.plant` -- the stiff-integrator plant (CVODES/IDAS), one sample per step;
* :mod:`vehicle_sim.scenario` -- initial offsets and disturbances of a closed-loop run;
* :mod:`vehicle_sim.report` -- the ``dnc-mpc vehicle-model`` subcommand.

Submodules are imported on demand (CasADi is heavy); this package imports nothing but sets
the same one-BLAS-thread default as :mod:`dnc_mpc_ros` (before the node's message modules
import numpy).
"""
import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
