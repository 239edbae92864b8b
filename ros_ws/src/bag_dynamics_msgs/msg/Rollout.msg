# A predicted future of the scene: bag keypoints and free spheres, step by step.
#
# Frames and units follow REP 103: positions in metres, right-handed, z up.
# Orientations carry no information (keypoints and spheres are points) and are
# the identity quaternion.

uint8 MODE_ONE_STAGE = 1      # PPM (h = 1) chained step by step
uint8 MODE_TWO_STAGE = 2      # APM + PPM (h = 1) chained step by step
uint8 MODE_MIXED_HORIZON = 3  # two-stage h = 5 to the anchors, h = 1 in between

# stamp: stamp of the input state (the keypoint cloud) the prediction starts
#   from; step k is predicted for stamp + k * time_step.
# frame_id: the frame of every pose below (that of the input clouds).
std_msgs/Header header

# The mode that produced this rollout (one of the MODE_* constants).
uint8 mode

# Time between consecutive steps in seconds (that of the action).
float64 time_step

# keypoints[k - 1]: the bag keypoints k steps ahead, one pose per keypoint, in
# the order of the input keypoint cloud. Each PoseArray's header repeats the
# frame and carries the predicted step's stamp. Filled on the node's rollout
# topic and in a service answer whose request set include_poses; empty
# otherwise (the flat arrays below hold the same positions).
geometry_msgs/PoseArray[] keypoints

# spheres[k - 1]: the free spheres k steps ahead, in the order of the input
# sphere cloud (empty PoseArrays when the scene has no spheres); filled when
# keypoints is.
geometry_msgs/PoseArray[] spheres

# The same positions as flat float32 arrays, row-major (steps, num_keypoints, 3)
# and (steps, num_spheres, 3): coordinate j of keypoint i, k steps ahead, is
# keypoint_positions[((k - 1) * num_keypoints + i) * 3 + j]. Always filled,
# and by default all a service answer holds: what a planner or controller
# reading numpy arrays wants,
# np.asarray(rollout.keypoint_positions).reshape(rollout.steps, -1, 3).
uint32 steps
uint32 num_keypoints
uint32 num_spheres
float32[] keypoint_positions
float32[] sphere_positions
