# Parameters of the vehicle simulator node (vehicle_sim/node.py), a ROS 2 params file:
#   python -m vehicle_sim.node --ros-args --params-file config/vehicle_sim.yaml
# The values are the node's defaults (test_vehicle_sim_node.py keeps the two in step).
# Wall time = the machine's steady clock; sim time = k * sample_time, published on /clock.
vehicle_sim:
  ros__parameters:
    # config/scenarios/<name>.yaml, or a path to a scenario file (initial offset, disturbances,
    # duration)
    scenario: cornering
    # vehicle parameter file; "" = config/vehicle.yaml
    vehicle_config: ""
    # lockstep: publish sample k, wait for all four wheel commands for k, integrate, publish
    #           k+1 (deterministic, faster than real time);
    # realtime: integrate on a wall timer at 1/sample_time with the latest commands
    mode: lockstep
    # sample time Ts of the plant and of the published linear model, s (paper: 0.1)
    sample_time: 0.1
    # lock-step: wall time to wait for a wheel's command before holding its previous torque
    # (counted in /diagnostics), s; may be changed at run time
    command_timeout: 1.0
    # commands are clamped to +-torque_limit, N m (paper: motor limits +-400 N m)
    torque_limit: 400.0
    # stiff plant integrator (the wheel-spin modes have millisecond time constants): cvodes
    # (BDF) or idas
    integrator: cvodes
    # integrator tolerances (absolute in the units of x: m/s, rad, rad/s)
    abstol: 1.0e-10
    reltol: 1.0e-8
    # wall time between ready-to-start and sample 0, so that subscribers connect, s
    start_delay: 1.0
    # lock-step: hold sample 0 until every wheel/<name>/torque_cmd topic has a publisher ...
    wait_for_controllers: true
    # ... or until this many seconds after start-up (then start anyway, with a warning), s
    start_timeout: 10.0
    # shut down (exit code 0) once the scenario's duration is simulated
    wait_for_subscribers: ""   # e.g. "bag_recorder": hold sample 0 until it subscribes
    exit_on_done: true
