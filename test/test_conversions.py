"""Message conversion against the Jazzy classes of rosbags' typestore (rclpy's field names and types).

Every built message is serialized to CDR with the Jazzy typestore and decoded again, which
fails on a wrong field name, a missing field or a wrong type.
"""

from __future__ import annotations

import dataclasses
import re
from functools import lru_cache

import numpy as np
import pytest
from rosbags.typesys import get_types_from_msg

from motion_primitives_ros import conversions as cv
from motion_primitives_ros.bags import typestore
from motion_primitives_ros.resources import interface_files
from motion_primitives_ros.service import (
    DeleteResponse, GeneralizeResponse, GeneratedTrajectory, LearnResponse, ModelInfo,
)

NS = 1_000_000_000
STAMP = 1_700_000_123 * NS + 456_789_000


@lru_cache(maxsize=1)
def store():
    """The package typestore plus this package's srv request/response types (test-only names)."""
    types = {}
    for path in interface_files("srv"):
        request, response = path.read_text(encoding="utf-8").split("\n---\n")
        for text, part in ((request, "Request"), (response, "Response")):
            text = re.sub(r"^ModelInfo", "motion_primitives_ros/ModelInfo", text, flags=re.M)
            types.update(get_types_from_msg(text, f"motion_primitives_ros/msg/{path.stem}_{part}"))
    result = typestore()
    result.register(types)
    return result


def factory() -> cv.MessageFactory:
    return cv.rosbags_factory(store())


def round_trip(message, type_name):
    s = store()
    return s.deserialize_cdr(s.serialize_cdr(message, type_name), type_name)


def info(dim: int = 3, names=("x", "y", "z"), frame="table") -> ModelInfo:
    return ModelInfo(model_id="pot", encoder="promp", num_kernels=5, dimensions=dim, frame_id=frame,
                     joint_names=tuple(names), num_parameters=99, num_demonstrations=34, typical_duration=0.86,
                     training_rmse=0.0062, created_ns=STAMP)


def cartesian_result(num: int = 21, rate: float = 20.0, covariances: bool = True) -> GeneratedTrajectory:
    t = np.arange(num) / rate
    positions = np.column_stack([np.sin(t), np.cos(2 * t), t ** 2])
    velocities = np.column_stack([np.cos(t), -2 * np.sin(2 * t), 2 * t])
    accelerations = np.column_stack([-np.sin(t), -4 * np.cos(2 * t), 2 + 0 * t])
    angle = np.linspace(0, np.pi / 2, num)
    orientations = np.column_stack([0 * t, 0 * t, np.sin(angle / 2), np.cos(angle / 2)])
    cov = np.arange(num * 9, dtype=float).reshape(num, 3, 3) if covariances else None
    return GeneratedTrajectory(model=info(), t=t, positions=positions, velocities=velocities,
                               accelerations=accelerations, orientations=orientations, covariances=cov, rate=rate)


def joint_result() -> GeneratedTrajectory:
    t = np.arange(5) / 100.0
    positions = np.column_stack([t, -t])
    return GeneratedTrajectory(model=info(2, ("shoulder", "elbow"), ""), t=t, positions=positions,
                               velocities=np.ones((5, 2)) * [1, -1], accelerations=np.zeros((5, 2)),
                               orientations=None, covariances=None, rate=100.0)


# ---------------------------------------------------------------------- times
@pytest.mark.parametrize("ns, expected", [(0, (0, 0)), (1_500_000_000, (1, 500_000_000)), (-1, (-1, 999_999_999)),
                                          (-1_500_000_000, (-2, 500_000_000)), (STAMP, (1_700_000_123, 456_789_000))])
def test_split_ns_keeps_nanosec_in_range(ns, expected):
    assert cv.split_ns(ns) == expected
    message = cv.time_message(factory(), ns)
    assert (message.sec, message.nanosec) == expected and cv.stamp_to_ns(message) == ns


def test_duration_conversion_round_trips_to_the_nanosecond():
    for seconds in (0.0, 0.86, 2.5, 1e-9, 123.456789012):
        message = cv.duration_message(factory(), seconds)
        assert 0 <= message.nanosec < NS
        assert cv.duration_to_seconds(message) == pytest.approx(seconds, abs=0.5e-9)
    assert round_trip(cv.duration_message(factory(), 0.86), cv.DURATION).nanosec == 860_000_000


# ---------------------------------------------------------------------- Path
def test_path_poses_stamps_frames_positions_orientations():
    result = cartesian_result()
    path = round_trip(cv.path_message(factory(), result, STAMP), cv.PATH)
    assert path.header.frame_id == "table" and cv.stamp_to_ns(path.header.stamp) == STAMP
    assert len(path.poses) == 21
    stamps = np.array([cv.stamp_to_ns(p.header.stamp) for p in path.poses])
    assert stamps[0] == STAMP and np.all(np.diff(stamps) == 50_000_000)  # exactly 1/20 s apart
    assert {p.header.frame_id for p in path.poses} == {"table"}
    positions = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
    np.testing.assert_array_equal(positions, result.positions)
    quaternions = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
                             p.pose.orientation.w] for p in path.poses])
    np.testing.assert_array_equal(quaternions, result.orientations)


def test_path_is_empty_for_joint_space_and_failures():
    assert round_trip(cv.path_message(factory(), joint_result(), STAMP), cv.PATH).poses == []
    empty = round_trip(cv.path_message(factory(), None, STAMP), cv.PATH)
    assert empty.poses == [] and empty.header.frame_id == ""


# ---------------------------------------------------------------------- JointTrajectory
def test_joint_trajectory_points_match_the_result_and_the_rate():
    result = cartesian_result()
    message = round_trip(cv.joint_trajectory_message(factory(), result, STAMP), cv.JOINT_TRAJECTORY)
    assert message.joint_names == ["x", "y", "z"] and message.header.frame_id == "table"
    assert cv.stamp_to_ns(message.header.stamp) == STAMP and len(message.points) == 21
    times = np.array([cv.stamp_to_ns(p.time_from_start) for p in message.points])
    np.testing.assert_array_equal(times, np.arange(21) * 50_000_000)
    for name in ("positions", "velocities", "accelerations"):
        np.testing.assert_array_equal(np.array([getattr(p, name) for p in message.points]), getattr(result, name))
    assert all(p.effort.size == 0 for p in message.points)
    # the velocities carried are the derivative of the positions carried (central differences, O(h²))
    t = times / NS
    positions = np.array([p.positions for p in message.points])
    velocities = np.array([p.velocities for p in message.points])
    central = (positions[2:] - positions[:-2]) / (t[2:] - t[:-2])[:, None]
    np.testing.assert_allclose(velocities[1:-1], central, atol=4 * (1 / 20) ** 2)


def test_joint_names_are_carried_through_for_joint_space():
    message = round_trip(cv.joint_trajectory_message(factory(), joint_result(), STAMP), cv.JOINT_TRAJECTORY)
    assert message.joint_names == ["shoulder", "elbow"] and message.header.frame_id == ""
    assert [cv.stamp_to_ns(p.time_from_start) for p in message.points] == [0, 10_000_000, 20_000_000, 30_000_000, 40_000_000]


def test_setpoints():
    result = cartesian_result()
    pose = round_trip(cv.pose_stamped_message(factory(), result, 7, STAMP), cv.POSE_STAMPED)
    assert cv.stamp_to_ns(pose.header.stamp) == STAMP and pose.pose.position.x == result.positions[7, 0]
    point = round_trip(cv.setpoint_trajectory_message(factory(), joint_result(), 3, STAMP), cv.JOINT_TRAJECTORY)
    assert len(point.points) == 1 and cv.stamp_to_ns(point.points[0].time_from_start) == 0
    np.testing.assert_array_equal(point.points[0].positions, joint_result().positions[3])


# ---------------------------------------------------------------------- responses and requests
def test_generalize_response_covariances_row_major():
    response_type = "motion_primitives_ros/msg/Generalize_Response"
    result = cartesian_result(num=4)
    response = store().types[response_type](success=False, message="", path=cv.path_message(factory(), None, 0),
                                             trajectory=cv.joint_trajectory_message(factory(), None, 0),
                                             covariances=np.zeros(0), raw_start_error=0.0, raw_goal_error=0.0,
                                             boundary_tracking=False)
    cv.fill_generalize_response(response, factory(), GeneralizeResponse(True, "ok", result), STAMP)
    decoded = round_trip(response, response_type)
    assert decoded.success and decoded.message == "ok" and decoded.covariances.shape == (4 * 9,)
    for sample, row, column in ((0, 0, 0), (2, 1, 2), (3, 2, 1)):
        assert decoded.covariances[sample * 9 + row * 3 + column] == result.covariances[sample, row, column]
    cv.fill_generalize_response(response, factory(), GeneralizeResponse(True, "ok", cartesian_result(covariances=False)), STAMP)
    assert round_trip(response, response_type).covariances.shape == (0,)
    cv.fill_generalize_response(response, factory(), GeneralizeResponse(False, "rate: bad"), STAMP)
    failed = round_trip(response, response_type)
    assert (failed.success, failed.message, failed.path.poses, failed.trajectory.points) == (False, "rate: bad", [], [])
    assert (failed.raw_start_error, failed.raw_goal_error, failed.boundary_tracking) == (0.0, 0.0, False)


def test_generalize_response_reports_the_raw_end_errors_and_the_boundary_step():
    """The raw output's end errors and whether a boundary step was applied reach the message."""
    response_type = "motion_primitives_ros/msg/Generalize_Response"
    result = dataclasses.replace(cartesian_result(num=4), raw_start_error=0.25, raw_goal_error=1.5e-3,
                                 boundary_step="tracking")
    response = store().types[response_type](success=False, message="", path=cv.path_message(factory(), None, 0),
                                             trajectory=cv.joint_trajectory_message(factory(), None, 0),
                                             covariances=np.zeros(0), raw_start_error=0.0, raw_goal_error=0.0,
                                             boundary_tracking=False)
    cv.fill_generalize_response(response, factory(), GeneralizeResponse(True, "ok", result), STAMP)
    decoded = round_trip(response, response_type)
    assert (decoded.raw_start_error, decoded.raw_goal_error, decoded.boundary_tracking) == (0.25, 1.5e-3, True)


def test_learn_list_delete_responses():
    learn_type = "motion_primitives_ros/msg/Learn_Response"
    response = store().types[learn_type](success=False, message="", model=cv.model_info_message(factory(), None))
    cv.fill_learn_response(response, factory(), LearnResponse(True, "learned", info()))
    decoded = round_trip(response, learn_type)
    assert decoded.model.model_id == "pot" and decoded.model.joint_names == ["x", "y", "z"]
    assert (decoded.model.num_kernels, decoded.model.dimensions, decoded.model.num_parameters) == (5, 3, 99)
    assert decoded.model.training_rmse == 0.0062 and cv.stamp_to_ns(decoded.model.created) == STAMP
    cv.fill_learn_response(response, factory(), LearnResponse(False, "encoder: x"))
    assert round_trip(response, learn_type).model.model_id == ""
    list_type = "motion_primitives_ros/msg/ListModels_Response"
    listing = store().types[list_type](models=[])
    cv.fill_list_models_response(listing, factory(), [info(), info(2, ("a", "b"), "")])
    assert [m.joint_names for m in round_trip(listing, list_type).models] == [["x", "y", "z"], ["a", "b"]]
    delete_type = "motion_primitives_ros/msg/DeleteModel_Response"
    deleted = cv.fill_delete_response(store().types[delete_type](success=False, message=""), DeleteResponse(True, "gone"))
    assert round_trip(deleted, delete_type).message == "gone"


def test_read_requests():
    types = store().types
    pose = cv.pose_message(factory(), (0.4, 0.0, 0.02), (0.0, 0.0, 0.6, 0.8))
    goal = cv.pose_message(factory(), (0.2, 0.3, 0.1), (0.0, 0.0, 0.0, 1.0))
    message = types["motion_primitives_ros/msg/Generalize_Request"](
        model_id="pot", start=pose, goal=goal, start_positions=np.array([1.0, 2.0, 3.0]),
        goal_positions=np.zeros(0), duration=types[cv.DURATION](sec=1, nanosec=250_000_000), rate=50.0, stream=True)
    request = cv.read_generalize_request(round_trip(message, "motion_primitives_ros/msg/Generalize_Request"))
    assert request.model_id == "pot" and request.start.position == (0.4, 0.0, 0.02)
    assert request.start.orientation == (0.0, 0.0, 0.6, 0.8) and request.goal.position == (0.2, 0.3, 0.1)
    assert request.start_positions == [1.0, 2.0, 3.0] and request.goal_positions == []
    assert (request.duration, request.rate, request.stream) == (1.25, 50.0, True)
    learn = types["motion_primitives_ros/msg/Learn_Request"](
        bag_path="/b.mcap", topics=["/demonstrations"], encoder="dmp", num_kernels=11, model_id="m", action="push",
        participant="p01", demo_ids=["a", "b"], parameters_yaml="{alpha: 2}")
    parsed = cv.read_learn_request(round_trip(learn, "motion_primitives_ros/msg/Learn_Request"))
    assert (parsed.bag_path, parsed.topics, parsed.encoder, parsed.num_kernels) == ("/b.mcap", ["/demonstrations"], "dmp", 11)
    assert (parsed.model_id, parsed.action, parsed.participant, parsed.demo_ids, parsed.parameters_yaml) == (
        "m", "push", "p01", ["a", "b"], "{alpha: 2}")


def test_srv_fields_are_the_public_contract():
    import dataclasses

    def fields(name):
        return [f.name for f in dataclasses.fields(store().types[name]) if not f.name.startswith("__")]

    assert fields("motion_primitives_ros/msg/Learn_Request") == [
        "bag_path", "topics", "encoder", "num_kernels", "model_id", "action", "participant", "demo_ids", "parameters_yaml"]
    assert fields("motion_primitives_ros/msg/Learn_Response") == ["success", "message", "model"]
    assert fields("motion_primitives_ros/msg/Generalize_Request") == [
        "model_id", "start", "goal", "start_positions", "goal_positions", "duration", "rate", "stream"]
    assert fields("motion_primitives_ros/msg/Generalize_Response") == [
        "success", "message", "path", "trajectory", "covariances", "raw_start_error", "raw_goal_error",
        "boundary_tracking"]
    assert fields("motion_primitives_ros/msg/ListModels_Response") == ["models"]
    assert fields("motion_primitives_ros/msg/DeleteModel_Request") == ["model_id"]
    assert fields("motion_primitives_ros/msg/DeleteModel_Response") == ["success", "message"]


def test_rclpy_factory_makes_typed_float_arrays():
    pytest.importorskip("rosidl_runtime_py")
    made = cv.rclpy_factory()
    values = made.float_array(np.array([1.0, 2.0]))
    assert values.typecode == "d" and list(values) == [1.0, 2.0]
