# Metadata of one trajectory (episode) in a dataset bag, published once at the
# episode's first frame. The task index and its parameters follow Table I of
# the paper (Weng, Paus et al.): tasks 1-10 are soft, 11-20 the same rows stiff.

uint8 STIFFNESS_SOFT = 0
uint8 STIFFNESS_STIFF = 1

uint8 CONTENT_EMPTY = 0
uint8 CONTENT_SPHERE_INSIDE = 1

uint8 HANDLE_FIXED = 0     # grasped and held in place
uint8 HANDLE_RELEASED = 1  # loose
uint8 HANDLE_MOVING = 2    # grasped and moved along the action's trajectory

uint8 ACTION_PUSHING = 0   # a sphere effector pushes towards the bag or a sphere
uint8 ACTION_CIRCLE = 1    # the left handle moves along a circle
uint8 ACTION_OPENING = 2   # the left handle moves away from the fixed right one
uint8 ACTION_LIFTING = 3   # the left handle lifts the bag from the table

uint8 SPLIT_TRAIN = 0
uint8 SPLIT_VALID = 1
uint8 SPLIT_TEST = 2

uint8 SOURCE_GENERATED = 0  # this project's MuJoCo simulator
uint8 SOURCE_PUBLISHED = 1  # the paper's published HDF5 files (Unity / Obi)
uint8 SOURCE_RECORDED = 2   # a robot's recording of the node's input topics (bagdyn import-recording)

# stamp: bag time of the episode's first frame; frame_id: the frame of the
# episode's clouds and actions.
std_msgs/Header header

# Task 1 .. 20 and its parameters (one of the constants above each).
uint8 task_index
uint8 stiffness
uint8 content
uint8 left_handle
uint8 right_handle
uint8 action

uint8 split
# Index of the trajectory within its task and split (0-based).
uint32 trajectory_index
uint8 source
# Seed the simulator generated the trajectory from (0 for published data).
uint64 seed
# The published file's `randomname` of the trajectory, or a generated name.
string name

# Number of frames in the episode and the time between them in seconds
# (61 and 0.1 in the dataset).
uint32 num_frames
float64 time_step
