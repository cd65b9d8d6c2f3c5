"""The rclpy node, in-process: services, latched topics, setpoint streaming, concurrency, entry point.

Skipped without ROS 2 (no rclpy); written for a sourced Jazzy with this package built.
"""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Path as PathMessage  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from motion_primitives_ros import node as node_module  # noqa: E402
from motion_primitives_ros.resources import bags_dir  # noqa: E402
from motion_primitives_ros.srv import DeleteModel, Generalize, Learn, ListModels  # noqa: E402

SAMPLE_BAG = str(bags_dir() / "sample_synth.mcap")
TIMEOUT = 30.0


def wait_for(predicate, timeout: float = TIMEOUT, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


class Harness:
    """The node and a client node on one MultiThreadedExecutor spinning in a thread."""

    def __init__(self, model_dir) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = node_module.MotionPrimitivesNode(context=self.context, parameter_overrides=[
            Parameter("model_dir", Parameter.Type.STRING, str(model_dir)),
            Parameter("default_num_kernels", Parameter.Type.INTEGER, 5),
        ])
        self.client_node = rclpy.create_node("motion_primitives_test_client", context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client_node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.clients = {}

    def call(self, srv_type, name: str, request, timeout: float = TIMEOUT):
        future = self.call_async(srv_type, name, request)
        wait_for(future.done, timeout, f"{name} to answer")
        return future.result()

    def call_async(self, srv_type, name: str, request):
        if name not in self.clients:
            self.clients[name] = self.client_node.create_client(srv_type, f"/motion_primitives/{name}")
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=TIMEOUT), f"/motion_primitives/{name} not available"
        return client.call_async(request)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.client_node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=10)


@pytest.fixture
def harness(tmp_path):
    harness = Harness(tmp_path / "models")
    yield harness
    harness.close()


def learn_request(**fields) -> Learn.Request:
    request = Learn.Request(bag_path=SAMPLE_BAG, encoder="dmp", num_kernels=5, action="put_on_top",
                            participant="p01", model_id="pot_dmp")
    for key, value in fields.items():
        setattr(request, key, value)
    return request


def generalize_request(**fields) -> Generalize.Request:
    request = Generalize.Request(model_id="pot_dmp")
    request.start.position.x, request.start.position.y, request.start.position.z = 0.40, 0.00, 0.02
    request.goal.position.x, request.goal.position.y, request.goal.position.z = 0.20, 0.30, 0.10
    request.goal.orientation.z, request.goal.orientation.w = 0.7071067811865476, 0.7071067811865476
    request.rate = 50.0
    request.duration.sec, request.duration.nanosec = 0, 800_000_000
    for key, value in fields.items():
        setattr(request, key, value)
    return request


def test_parameters_are_declared_with_descriptions_and_ranges(harness):
    node = harness.node
    assert node.get_name() == "motion_primitives"
    assert node.get_parameter("default_num_kernels").value == 5
    descriptor = node.describe_parameter("default_num_kernels")
    assert descriptor.description and descriptor.integer_range[0].from_value == 1
    assert descriptor.integer_range[0].to_value == 50
    assert node.describe_parameter("max_rate").floating_point_range[0].to_value == 10000.0
    assert node.get_parameter("allowed_bag_dirs").type_ == Parameter.Type.STRING_ARRAY


def test_learn_generalize_list_delete_and_latched_topics(harness):
    learned = harness.call(Learn, "learn", learn_request())
    assert learned.success, learned.message
    assert (learned.model.model_id, learned.model.encoder, learned.model.num_kernels) == ("pot_dmp", "dmp", 5)
    assert list(learned.model.joint_names) == ["x", "y", "z"] and learned.model.frame_id == "table"

    answer = harness.call(Generalize, "generalize", generalize_request())
    assert answer.success, answer.message
    assert len(answer.path.poses) == 41 and len(answer.trajectory.points) == 41  # 0.8 s at 50 Hz
    assert answer.path.header.frame_id == "table" and list(answer.trajectory.joint_names) == ["x", "y", "z"]
    first, last = answer.path.poses[0].pose, answer.path.poses[-1].pose
    assert (first.position.x, first.position.y, first.position.z) == pytest.approx((0.40, 0.00, 0.02), abs=1e-9)
    assert (last.position.x, last.position.y, last.position.z) == pytest.approx((0.20, 0.30, 0.10), abs=1e-6)
    assert last.orientation.z == pytest.approx(0.7071067811865476)
    point = answer.trajectory.points[10]
    assert (point.time_from_start.sec, point.time_from_start.nanosec) == (0, 200_000_000)
    assert len(point.velocities) == 3 and len(point.accelerations) == 3
    assert len(answer.covariances) == 0  # DMP has none

    received = {"path": [], "trajectory": []}
    harness.client_node.create_subscription(PathMessage, "/motion_primitives/path",
                                            received["path"].append, node_module.LATCHED_QOS)
    harness.client_node.create_subscription(JointTrajectory, "/motion_primitives/joint_trajectory",
                                            received["trajectory"].append, node_module.LATCHED_QOS)
    wait_for(lambda: received["path"] and received["trajectory"], what="the latched topics")
    assert len(received["path"][-1].poses) == 41 and len(received["trajectory"][-1].points) == 41

    models = harness.call(ListModels, "list_models", ListModels.Request()).models
    assert [m.model_id for m in models] == ["pot_dmp"]
    deleted = harness.call(DeleteModel, "delete_model", DeleteModel.Request(model_id="pot_dmp"))
    assert deleted.success and harness.call(ListModels, "list_models", ListModels.Request()).models == []


def test_bad_requests_answer_with_the_field_and_the_node_keeps_serving(harness):
    bad = harness.call(Learn, "learn", learn_request(bag_path="/etc/passwd"))
    assert not bad.success and bad.message.startswith("bag_path: ")
    bad = harness.call(Learn, "learn", learn_request(num_kernels=99))
    assert bad.message.startswith("num_kernels: 99 is out of range")
    bad = harness.call(Generalize, "generalize", generalize_request(model_id="missing"))
    assert not bad.success and bad.message.startswith("model_id: 'missing' is unknown")
    assert bad.path.poses == [] and bad.trajectory.points == []
    assert harness.call(Learn, "learn", learn_request()).success
    bad = harness.call(Generalize, "generalize", generalize_request(start_positions=[1.0, 2.0]))
    assert bad.message.startswith("start_positions: expected 3 values")
    bad = harness.call(Generalize, "generalize", generalize_request(rate=-1.0))
    assert bad.message.startswith("rate: -1.0 Hz is invalid")
    assert harness.call(Generalize, "generalize", generalize_request()).success


def test_setpoints_stream_at_the_rate_and_the_next_request_cancels(harness):
    assert harness.call(Learn, "learn", learn_request()).success
    setpoints = []
    harness.client_node.create_subscription(PoseStamped, "/motion_primitives/setpoint", setpoints.append, 10)
    time.sleep(0.5)  # discovery of the setpoint subscription
    answer = harness.call(Generalize, "generalize", generalize_request(stream=True, rate=20.0))
    assert answer.success
    wait_for(lambda: len(setpoints) >= 17, what="17 setpoints (0.8 s at 20 Hz)")
    time.sleep(0.3)
    assert len(setpoints) == 17
    stamps = [p.header.stamp.sec * 1_000_000_000 + p.header.stamp.nanosec for p in setpoints]
    assert [b - a for a, b in zip(stamps, stamps[1:])] == [50_000_000] * 16
    assert setpoints[-1].pose.position.x == pytest.approx(answer.path.poses[-1].pose.position.x)

    setpoints.clear()
    long = generalize_request(stream=True, rate=10.0)
    long.duration.sec, long.duration.nanosec = 5, 0
    assert harness.call(Generalize, "generalize", long).success
    wait_for(lambda: len(setpoints) >= 3, what="the long stream to start")
    assert harness.call(Generalize, "generalize", generalize_request()).success  # cancels it
    count = len(setpoints)
    time.sleep(0.5)
    assert len(setpoints) <= count + 1 and len(setpoints) < 20 and not harness.node.streaming


def test_a_long_learn_does_not_block_list_or_generalize(harness):
    assert harness.call(Learn, "learn", learn_request()).success
    slow = learn_request(encoder="tpgmm", num_kernels=11, action="pick_and_place", participant="", model_id="slow")
    learning = harness.call_async(Learn, "learn", slow)
    time.sleep(0.2)
    started = time.monotonic()
    assert harness.call(ListModels, "list_models", ListModels.Request()).models
    assert harness.call(Generalize, "generalize", generalize_request()).success
    answered = time.monotonic() - started
    assert not learning.done(), "the learn finished too fast to show anything; use a slower one"
    assert answered < 1.0
    wait_for(learning.done, 120, "the slow learn")
    assert learning.result().success, learning.result().message


def test_entry_point_serves_and_shuts_down_cleanly(tmp_path):
    status = []
    thread = threading.Thread(target=lambda: status.append(node_module.main(
        ["--ros-args", "-p", f"model_dir:={tmp_path / 'models'}"])), daemon=True)
    thread.start()
    context = rclpy.Context()
    rclpy.init(context=context)
    client_node = rclpy.create_node("entry_point_client", context=context)
    executor = MultiThreadedExecutor(context=context)
    executor.add_node(client_node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        client = client_node.create_client(ListModels, "/motion_primitives/list_models")
        assert client.wait_for_service(timeout_sec=TIMEOUT)
        future = client.call_async(ListModels.Request())
        wait_for(future.done, what="list_models from the entry point's node")
        assert future.result().models == []
    finally:
        executor.shutdown()
        client_node.destroy_node()
        rclpy.try_shutdown(context=context)
    rclpy.shutdown()  # the default context main() initialized: what Ctrl-C does
    thread.join(timeout=TIMEOUT)
    assert not thread.is_alive() and status == [0]
