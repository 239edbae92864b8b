"""ROS 2 side of bag_dynamics: message conversions and the predictor node."""
