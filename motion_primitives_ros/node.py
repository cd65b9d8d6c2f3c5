"""The ROS 2 node ``motion_primitives`` (DESIGN §7.2): the only module that imports rclpy.

A thin shell: parameters → :class:`ServiceSettings`, service requests →
:mod:`conversions` → :class:`MotionPrimitivesService` → responses and topics.

- Services (relative, so under the node's namespace): ``~/learn``, ``~/generalize``,
  ``~/list_models``, ``~/delete_model``.
- Topics: ``~/path`` (``nav_msgs/Path``) and ``~/joint_trajectory``
  (``trajectory_msgs/JointTrajectory``), latched (reliable, transient local, depth 1), with
  every successful generalization; ``~/setpoint`` streamed on request at the trajectory's
  own rate by a timer — ``geometry_msgs/PoseStamped`` for Cartesian models, a single-point
  ``JointTrajectory`` for joint-space models (the publisher is re-created when the kind
  changes) — and cancelled by the next generalize request.
- Concurrency: a ``MultiThreadedExecutor``; learning runs in its own mutually exclusive
  callback group (one fit at a time), generalize / list / delete in a reentrant group, the
  setpoint timer in a third, so a long SEDS or TP-GMM fit never blocks generalize or list.
- Ctrl-C (or ``rclpy.shutdown()``) ends ``main`` cleanly with status 0.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMessage
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory

from motion_primitives_ros import conversions as cv
from motion_primitives_ros.encoders import ENCODERS
from motion_primitives_ros.service import GeneratedTrajectory, MotionPrimitivesService, ServiceSettings, parse_parameters_yaml
from motion_primitives_ros.srv import DeleteModel, Generalize, Learn, ListModels

NODE_NAME = "motion_primitives"
EXECUTOR_THREADS = 4
#: reliable + transient local: a late subscriber still gets the last result ("latched")
LATCHED_QOS = QoSProfile(
    history=QoSHistoryPolicy.KEEP_LAST, depth=1,
    reliability=QoSReliabilityPolicy.RELIABLE, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL,
)
SETPOINT_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)


def _descriptor(description: str, *, integers: tuple[int, int] | None = None,
                floats: tuple[float, float] | None = None, constraints: str = "") -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description, read_only=True, additional_constraints=constraints)
    if integers is not None:
        descriptor.integer_range = [IntegerRange(from_value=integers[0], to_value=integers[1], step=1)]
    if floats is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=floats[0], to_value=floats[1], step=0.0)]
    return descriptor


@dataclass
class _Stream:
    """A setpoint stream in progress: the result, the next sample and the planned start stamp."""

    result: GeneratedTrajectory
    start_ns: int
    offsets_ns: list[int]
    next_index: int = 0


class MotionPrimitivesNode(Node):
    """The node; ``node_options`` go to :class:`rclpy.node.Node` (context, parameter_overrides, namespace…)."""

    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.factory = cv.rclpy_factory()
        self.service = MotionPrimitivesService(self._declare_settings(), clock_ns=lambda: self.get_clock().now().nanoseconds)
        for problem in self.service.store.problems:
            self.get_logger().warning(f"model_dir: skipped {problem}")
        self.get_logger().info(
            f"{len(self.service.store.ids())} models in {self.service.store.folder}; bags allowed from "
            f"{[str(p) for p in self.service.settings.bag_roots() or []]}")

        self._learn_group = MutuallyExclusiveCallbackGroup()
        self._query_group = ReentrantCallbackGroup()
        self._stream_group = MutuallyExclusiveCallbackGroup()
        self.path_publisher = self.create_publisher(PathMessage, "~/path", LATCHED_QOS)
        self.trajectory_publisher = self.create_publisher(JointTrajectory, "~/joint_trajectory", LATCHED_QOS)
        self._stream_lock = threading.Lock()
        self._stream: _Stream | None = None
        self._stream_timer = None
        self._setpoint_publisher = None
        self._setpoint_cartesian: bool | None = None
        self.create_service(Learn, "~/learn", self._on_learn, callback_group=self._learn_group)
        self.create_service(Generalize, "~/generalize", self._on_generalize, callback_group=self._query_group)
        self.create_service(ListModels, "~/list_models", self._on_list_models, callback_group=self._query_group)
        self.create_service(DeleteModel, "~/delete_model", self._on_delete_model, callback_group=self._query_group)

    # ------------------------------------------------------------------ parameters
    def _declare_settings(self) -> ServiceSettings:
        encoders = ", ".join(sorted(ENCODERS))
        model_dir = self.declare_parameter("model_dir", "~/.ros/motion_primitives/models", _descriptor(
            "folder of the learned models (<model_id>.json); created if missing, reloaded on start")).value
        allowed = self.declare_parameter("allowed_bag_dirs", [""], _descriptor(
            "folders bags may be read from (symlinks and '..' resolved first); the package's bags/ is always "
            "allowed; empty strings are ignored")).value
        default_encoder = self.declare_parameter("default_encoder", "dmp", _descriptor(
            "encoder used when a learn request leaves it empty", constraints=f"one of: {encoders}")).value
        default_kernels = self.declare_parameter("default_num_kernels", 11, _descriptor(
            "K used when a learn request gives 0", integers=(1, 50))).value
        frame_id = self.declare_parameter("frame_id", "world", _descriptor(
            "frame of Cartesian demonstrations that carry none")).value
        default_rate = self.declare_parameter("default_rate", 0.0, _descriptor(
            "samples per second when a generalize request gives 0; 0 = the demonstrations' own rate (Hz)",
            floats=(0.0, 10000.0))).value
        max_rate = self.declare_parameter("max_rate", 1000.0, _descriptor(
            "highest sample rate a generalize request may ask for (Hz)", floats=(1.0, 10000.0))).value
        max_duration = self.declare_parameter("max_duration", 600.0, _descriptor(
            "longest duration a generalize request may ask for (s)", floats=(0.01, 86400.0))).value
        max_samples = self.declare_parameter("max_samples", 100000, _descriptor(
            "most samples one generalization may have", integers=(2, 10_000_000))).value
        hyperparameters = {}
        for name in sorted(ENCODERS):
            text = self.declare_parameter(f"hyperparameters.{name}", "", _descriptor(
                f"YAML mapping of default {name} hyperparameters, overridden by a request's parameters_yaml, "
                "e.g. '{exact_boundaries: true}'")).value
            hyperparameters[name] = parse_parameters_yaml(text, f"hyperparameters.{name}")
        return ServiceSettings(
            model_dir=Path(model_dir), allowed_bag_dirs=tuple(Path(d) for d in allowed if d),
            default_encoder=default_encoder, default_num_kernels=int(default_kernels),
            hyperparameters=hyperparameters, frame_id=frame_id, default_rate=float(default_rate),
            max_rate=float(max_rate), max_duration=float(max_duration), max_samples=int(max_samples),
        )

    # ------------------------------------------------------------------ services
    def _on_learn(self, request: Any, response: Any) -> Any:
        answer = self.service.learn(cv.read_learn_request(request))
        (self.get_logger().info if answer.success else self.get_logger().warning)(f"learn: {answer.message}")
        return cv.fill_learn_response(response, self.factory, answer)

    def _on_generalize(self, request: Any, response: Any) -> Any:
        self.cancel_stream()
        answer = self.service.generalize(cv.read_generalize_request(request))
        stamp_ns = self.get_clock().now().nanoseconds
        cv.fill_generalize_response(response, self.factory, answer, stamp_ns)
        if not answer.success:
            self.get_logger().warning(f"generalize: {answer.message}")
            return response
        if answer.trajectory.cartesian:
            self.path_publisher.publish(response.path)
        self.trajectory_publisher.publish(response.trajectory)
        if answer.stream:
            self._start_stream(answer.trajectory, stamp_ns)
        return response

    def _on_list_models(self, request: Any, response: Any) -> Any:
        return cv.fill_list_models_response(response, self.factory, self.service.list_models())

    def _on_delete_model(self, request: Any, response: Any) -> Any:
        answer = self.service.delete(request.model_id)
        (self.get_logger().info if answer.success else self.get_logger().warning)(f"delete_model: {answer.message}")
        return cv.fill_delete_response(response, answer)

    # ------------------------------------------------------------------ setpoint stream
    def _start_stream(self, result: GeneratedTrajectory, start_ns: int) -> None:
        with self._stream_lock:
            self._stop_stream_locked()
            if self._setpoint_cartesian is not result.cartesian:
                if self._setpoint_publisher is not None:
                    self.destroy_publisher(self._setpoint_publisher)
                kind = PoseStamped if result.cartesian else JointTrajectory
                self._setpoint_publisher = self.create_publisher(kind, "~/setpoint", SETPOINT_QOS)
                self._setpoint_cartesian = result.cartesian
            self._stream = _Stream(result, start_ns, cv.sample_offsets_ns(result.t))
            self._publish_next_setpoint_locked()
            self._stream_timer = self.create_timer(result.period, self._on_stream_tick, callback_group=self._stream_group)

    def _on_stream_tick(self) -> None:
        with self._stream_lock:
            if self._stream is not None:
                self._publish_next_setpoint_locked()
            if self._stream is None and self._stream_timer is not None:
                self._stream_timer.cancel()  # destroyed when the next stream starts or at shutdown

    def _publish_next_setpoint_locked(self) -> None:
        stream = self._stream
        index = stream.next_index
        stamp_ns = stream.start_ns + stream.offsets_ns[index]
        if stream.result.cartesian:
            message = cv.pose_stamped_message(self.factory, stream.result, index, stamp_ns)
        else:
            message = cv.setpoint_trajectory_message(self.factory, stream.result, index, stamp_ns)
        self._setpoint_publisher.publish(message)
        stream.next_index += 1
        if stream.next_index >= stream.result.num_samples:
            self._stream = None

    def _stop_stream_locked(self) -> None:
        self._stream = None
        if self._stream_timer is not None:
            self._stream_timer.cancel()
            self.destroy_timer(self._stream_timer)
            self._stream_timer = None

    def cancel_stream(self) -> None:
        """Stop a running setpoint stream (a no-op when none runs)."""
        with self._stream_lock:
            self._stop_stream_locked()

    @property
    def streaming(self) -> bool:
        with self._stream_lock:
            return self._stream is not None

    def destroy_node(self) -> None:
        self.cancel_stream()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run motion_primitives_ros motion_primitives_node``."""
    rclpy.init(args=args)
    node = None
    executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
    try:
        node = MotionPrimitivesNode()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # bad parameters: RequestError, ModelStoreError
        print(f"{NODE_NAME}: {exc}", file=sys.stderr)
        return 2
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
