# Parameters of predictor_node, read by launch/predictor.launch.py, or by hand:
#   ros2 run bag_dynamics_predictor predictor_node --ros-args -r __ns:=/bag_dynamics
#     --params-file $(ros2 pkg prefix bag_dynamics_predictor)/share/bag_dynamics_predictor/config/predictor.yaml
# "/**": whatever namespace and name the node is given.
/**:
  ros__parameters:
    task: 1                    # the installed bundle to load: share/bag_dynamics_predictor/bundles/task<N>
    bundle_path: ""            # a bundle folder; empty: the installed bundle of task
    mode: auto                 # auto (the bundle's choice on validation) | one-stage | two-stage | mixed-horizon
    max_steps: 120             # largest rollout a request or action may ask for
    max_input_age: 1.0         # s a received cloud stays usable for an action
    frame_id: ""               # z-up frame clouds and actions must be in; empty: the bundle's
    use_tf2: false             # move inputs in other frames into frame_id with tf2 (needs tf2_ros)
    sensor_qos: sensor_data    # sensor_data (best effort) | reliable
    torch_threads: 1           # per worker; 1: torch stalls with more when another process holds a core
    workers: 2                 # service requests predicted in parallel, beside one topic rollout
    autostart: true            # configure + activate at start; false: wait for a lifecycle manager
    stamp_tolerance: 0.5       # s an action's stamp may differ from its clouds' (stamp 0: now)
    service_markers: false     # also publish rollout_markers for service rollouts
    workspace_limit: 10.0      # m, largest |coordinate| of any position
    max_radius: 1.0            # m, largest sphere or action radius
    max_spheres: 64            # most free spheres in a scene
    max_action_positions: 2001 # most positions one action may carry
    max_request_positions: 65536  # most positions of one request in all (candidates x positions)
    min_time_step: 0.001       # s, range of an action's time_step
    max_time_step: 10.0
    device: cpu                # cpu | cuda
