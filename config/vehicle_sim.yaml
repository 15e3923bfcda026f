# Parameters of the vehicle simulator node (vehicle_sim/node.py), a ROS 2 params file; the
# wildcard key applies them to the node under any name or namespace (-r __ns:=/car1):
#   python -m vehicle_sim.node --ros-args --params-file config/vehicle_sim.yaml
# The values are the node's defaults (test_vehicle_sim_node.py keeps the two in step).
# Wall time = the machine's steady clock; sim time = k * sample_time, published on /clock.
/**:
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
    # (a timeout, counted in /diagnostics), s; read-only
    command_timeout: 1.0
    # SCHED_FIFO priority of the process (1 to 99; 0 = normal scheduling): ahead of every
    # normal process in real time; without the right to it, a warning and normal scheduling
    realtime_priority: 0
    # a wheel may go max_hold_samples samples in a row without a valid command (its previous
    # torque held); after that every wheel ramps, over safe_ramp_samples, to the equal torque
    # split (the mean of the last torques, no torque vectoring): the safe state, an ERROR
    # until every wheel sends valid commands again
    max_hold_samples: 10
    safe_ramp_samples: 10
    # commands are clamped to +-torque_limit, N m (paper: motor limits +-400 N m)
    torque_limit: 400.0
    # stiff plant integrator (the wheel-spin modes have millisecond time constants): cvodes
    # (BDF) or idas
    integrator: cvodes
    # integrator tolerances (absolute in the units of x: m/s, rad, rad/s)
    abstol: 1.0e-10
    reltol: 1.0e-8
    # the controller nodes that must be active (lifecycle state) and subscribed to the state
    # topics before sample 0; the centralized run names [centralized_controller]. They are
    # also the only accepted command publishers: wheel_controller_<w> for wheel w, another
    # name (centralized_controller) for all four; pinned by endpoint, any other writer is
    # refused (an ERROR naming it) while the pinned one's commands are applied
    controllers: [wheel_controller_front_left, wheel_controller_front_right,
                  wheel_controller_rear_left, wheel_controller_rear_right]
    # comma-separated: the node allowed to command each wheel (front_left, front_right,
    # rear_left, rear_right), for controller nodes renamed with -r __node:=...; "" = derived
    # from controllers
    command_sources: ""
    # false: do not wait for them (start after start_delay: open loop until commands come)
    wait_for_controllers: true
    # comma-separated node names that must subscribe to every per-sample topic before sample 0
    # (e.g. "bag_recorder", so that the bag holds the whole run)
    wait_for_subscribers: ""
    # QoS of /clock: reliable (a lock-step recorder needs every tick) or clock (ROS's clock
    # QoS, best effort depth 1; run bag_recorder with clock_best_effort:=true then)
    clock_qos: reliable
    # lock-step: a recorder node (e.g. "bag_recorder") that the simulator never runs more than
    # max_recorder_lag samples ahead of, by the recorder's recording/progress topic; ""= none.
    # With the recorder's durable_ack and a lag of 1, sample k+1 goes out only once sample k
    # is on disk: a SIGKILL of the recorder loses at most the sample in flight
    paced_by: ""
    max_recorder_lag: 1
    # longest wait for a lagging recorder; then the run goes on unpaced until it catches up
    # (warned and counted; the recorder reports what its bag misses), s. A recorder stopped
    # for 3 s needs about 5 s: after it resumes, DDS re-sends what it missed on its next
    # heartbeat
    recorder_timeout: 10.0
    # longest wait for all of the above; then the node exits with code 4 naming what is
    # missing (a design on a machine without a stored one takes about 15 s), s
    start_timeout: 60.0
    # wall time between everything ready and sample 0, s
    start_delay: 0.0
    # a run in which a command timed out (lock-step) or was late (real time) ends with exit
    # code 5 and the counts in its last log line, unless this is true
    tolerate_timeouts: false
    # wall time between /diagnostics statuses, s (and at once when the level changes)
    diagnostics_period: 1.0
    # shut down once the scenario's duration is simulated
    exit_on_done: true
