# A planned motion of the one object the robot controls, for the next steps.
#
# Frames and units follow REP 103: positions in metres, right-handed, z up.
# The dataset's actions move one object per task: a kinematic sphere effector
# that pushes (tasks 1, 2, 11, 12) or the left handle (all other tasks).

uint8 CONTROLLED_SPHERE_EFFECTOR = 0
uint8 CONTROLLED_LEFT_HANDLE = 1
uint8 CONTROLLED_RIGHT_HANDLE = 2

# stamp: time at which the object is at positions[0].
# frame_id: the frame of every position below; it must be the frame of the
#   keypoint and sphere clouds the action is applied to.
std_msgs/Header header

# Which object moves (one of the CONTROLLED_* constants).
uint8 controlled_object

# Radius of the controlled object in metres: the sphere effector's radius when
# pushing; for a handle, the radius of the grasp (the dataset uses 1e-5).
float64 radius

# Time between consecutive positions in seconds (0.1 in the dataset, 10 Hz).
float64 time_step

# Planned positions of the controlled object in header.frame_id, in metres:
# positions[0] is where it is now and positions[k] where it will be k steps
# (k * time_step seconds) later. A T-step rollout needs at least T + 1 points.
geometry_msgs/Point[] positions
