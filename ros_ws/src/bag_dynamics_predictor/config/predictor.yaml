# Parameters of predictor_node (ros2 run bag_dynamics_predictor predictor_node
#   --ros-args --params-file $(ros2 pkg prefix bag_dynamics_predictor)/share/bag_dynamics_predictor/config/predictor.yaml)
bag_dynamics_predictor:
  ros__parameters:
    bundle_path: ""            # empty: the installed committed bundle (share/bag_dynamics_predictor/bundles/task1)
    mode: mixed-horizon        # one-stage | two-stage | mixed-horizon
    max_steps: 120             # largest rollout a request or action may ask for
    max_input_age: 1.0         # s a received cloud stays usable for an action
    frame_id: ""               # frame clouds and actions must be in; empty: any
    sensor_qos: sensor_data    # sensor_data (best effort) | reliable
    torch_threads: 1           # 1: torch stalls with more when another process holds a core; 0: all cores
    device: cpu                # cpu | cuda
