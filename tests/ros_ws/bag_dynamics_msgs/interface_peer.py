"""The other process of the interface tests: echoes every bag_dynamics message
it receives on ``peer_in/<name>`` to ``peer_out/<name>``, and serves
``predict_rollout`` with a rollout computed from the request (each keypoint
moved by the action's displacement), so the caller can check what crossed."""

from __future__ import annotations

import rclpy
from bag_dynamics_msgs.msg import Action, Episode, Rollout
from bag_dynamics_msgs.srv import PredictRollout
from bag_dynamics_predictor.point_cloud import cloud_to_keypoints, cloud_to_spheres
from geometry_msgs.msg import Pose, PoseArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

MESSAGES = {"action": Action, "rollout": Rollout, "episode": Episode}


class InterfacePeer(Node):
    def __init__(self) -> None:
        super().__init__("interface_peer")
        self._echoes = []
        for name, msg_type in MESSAGES.items():
            publisher = self.create_publisher(msg_type, f"peer_out/{name}", 10)
            self._echoes.append(
                self.create_subscription(msg_type, f"peer_in/{name}", lambda m, p=publisher: p.publish(m), 10)
            )
        self._service = self.create_service(PredictRollout, "predict_rollout", self._predict)

    def _predict(self, request: PredictRollout.Request, response: PredictRollout.Response) -> PredictRollout.Response:
        keypoints = cloud_to_keypoints(request.keypoints)
        spheres = cloud_to_spheres(request.spheres)
        start = request.action.positions[0]
        response.rollout.header = request.keypoints.header
        response.rollout.mode = request.mode
        response.rollout.time_step = request.action.time_step
        for step in range(1, request.steps + 1):
            point = request.action.positions[step]
            shift = (point.x - start.x, point.y - start.y, point.z - start.z)
            response.rollout.keypoints.append(_poses(keypoints.positions, shift, request.keypoints.header))
            response.rollout.spheres.append(_poses(spheres.positions, (0.0, 0.0, 0.0), request.keypoints.header))
        response.success = True
        response.message = f"{request.steps} steps"
        return response


def _poses(positions: object, shift: tuple[float, float, float], header: object) -> PoseArray:
    poses = PoseArray(header=header)
    for x, y, z in positions:
        pose = Pose()
        # float(): rclpy stores a numpy float32 given to a float64 field as garbage.
        pose.position.x = float(x) + shift[0]
        pose.position.y = float(y) + shift[1]
        pose.position.z = float(z) + shift[2]
        poses.poses.append(pose)
    return poses


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = InterfacePeer()
    print("interface_peer ready", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
