"""The clouds a node keeps: the latest if fresh, the previous one by stamp, refusals that say why."""

import pytest
from bag_dynamics_predictor.cloud_history import CloudHistory
from bag_dynamics_predictor.limits import RequestError
from sensor_msgs.msg import PointCloud2

S = 1_000_000_000


def cloud(sec: int, nanosec: int = 0) -> PointCloud2:
    msg = PointCloud2()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


def test_latest_is_the_newest_while_fresh():
    history = CloudHistory()
    with pytest.raises(RequestError, match="no keypoints cloud received yet on /ns/keypoints"):
        history.latest("keypoints", 0, 1.0, "/ns/keypoints")
    first, second = cloud(10), cloud(11)
    history.keep("keypoints", first, 5 * S)
    history.keep("keypoints", second, 6 * S)
    assert history.latest("keypoints", 6 * S + S // 2, 1.0) is second
    with pytest.raises(RequestError, match=r"the latest keypoints cloud is 1.50 s old \(max_input_age 1.0\)"):
        history.latest("keypoints", 7 * S + S // 2, 1.0)
    history.clear()
    with pytest.raises(RequestError, match="no keypoints cloud received yet"):
        history.latest("keypoints", 0, 1.0)


def test_previous_is_the_cloud_stamped_nearest_one_step_before():
    history = CloudHistory(depth=4)
    for nanosec in (0, 100_000_000, 150_000_000, 200_000_000):
        history.keep("spheres", cloud(10, nanosec), 0)
    latest = history.latest("spheres", 0, 1.0)
    assert history.previous("spheres", latest, 0.1).header.stamp.nanosec == 100_000_000
    assert history.previous("spheres", latest, 0.05).header.stamp.nanosec == 150_000_000
    with pytest.raises(RequestError, match=r"no spheres cloud stamped 1.000 s before the latest \(the nearest is "
                                           r"0.200 s before it\)"):  # fmt: skip
        history.previous("spheres", latest, 1.0)
    history.keep("spheres", cloud(11), 0)  # depth 4: the oldest goes
    assert history.previous("spheres", history.latest("spheres", 0, 1.0), 0.9).header.stamp.nanosec == 100_000_000


def test_previous_needs_two_clouds():
    history = CloudHistory()
    history.keep("keypoints", cloud(1), 0)
    with pytest.raises(RequestError, match="only one keypoints cloud received yet"):
        history.previous("keypoints", cloud(1), 0.1)
