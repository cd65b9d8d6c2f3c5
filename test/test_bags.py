"""Bag I/O: typestore, round trips, independent MCAP decoding, every source, every bad input."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from motion_primitives_ros.bags import (
    DEMONSTRATION, BagError, LabeledDemonstration, Segmentation, list_topics, read_demonstrations, typestore,
    write_dataset,
)
from motion_primitives_ros.bags import writer as writer_module
from motion_primitives_ros.bags.cdr import stamped_point_layout
from motion_primitives_ros.resources import interface_files
from motion_primitives_ros.synthetic import point_to_point
from motion_primitives_ros.trajectory import Trajectory

T0 = 1_700_000_000 * 1_000_000_000
NS = 1_000_000_000


def cartesian_demos(count: int = 6, seed: int = 1) -> list[LabeledDemonstration]:
    rng = np.random.default_rng(seed)
    demos, stamp = [], T0
    for index in range(count):
        goal = [0.1 + 0.05 * index, 0.2, 0.05]
        trajectory = point_to_point([0.4, 0.0, 0.02], goal, 0.6 + 0.05 * index, lift=0.04, noise=0.001, rng=rng)
        demos.append(LabeledDemonstration(
            id=f"p0{index % 2 + 1}_push_{index}-1_r{index // 2 + 1}", action="push" if index % 3 else "hide",
            participant=f"p0{index % 2 + 1}", start_label="S", target_label=f"{index},1",
            target_object="small_cube" if index % 3 == 0 else "", repetition=index // 2 + 1, frame_id="table",
            joint_names=(), trajectory=trajectory, stamp_ns=stamp,
        ))
        stamp = demos[-1].end_ns + 2 * NS
    return demos


def joint_demos(count: int = 3) -> list[LabeledDemonstration]:
    rng = np.random.default_rng(7)
    demos, stamp = [], T0
    for index in range(count):
        t_ns = np.round(np.cumsum(rng.uniform(0.002, 0.004, 200)) * 1e9).astype(np.int64)
        t = (t_ns - t_ns[0]) / 1e9  # irregular sample times, whole nanoseconds
        positions = np.column_stack([np.sin(t * (index + 1)), np.cos(t), t ** 2, rng.normal(size=t.size)])
        demos.append(LabeledDemonstration(
            id=f"arm_{index}", action="reach", participant="robot", start_label="home", target_label="shelf",
            target_object="", repetition=index + 1, frame_id="base_link",
            joint_names=("j1", "j2", "j3", "j4"), trajectory=Trajectory(t, positions), stamp_ns=stamp,
        ))
        stamp = demos[-1].end_ns + NS
    return demos


def assert_same(written: list[LabeledDemonstration], read: list[LabeledDemonstration]) -> None:
    assert [d.id for d in read] == [d.id for d in written]
    for a, b in zip(written, read):
        for name in ("action", "participant", "start_label", "target_label", "target_object", "repetition",
                     "frame_id", "joint_names", "stamp_ns"):
            assert getattr(a, name) == getattr(b, name), name
        assert a.trajectory.t.tobytes() == b.trajectory.t.tobytes()
        assert a.trajectory.positions.tobytes() == b.trajectory.positions.tobytes()


def write_bag(path: Path, messages: list[tuple[str, str, int, object]], storage: str = "mcap") -> Path:
    """A bag with arbitrary messages (topic, msgtype, log time ns, message)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connections = {}
        for topic, msgtype, log_ns, message in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], log_ns, store.serialize_cdr(message, msgtype))
    return path


def stamp(ns: int):
    return typestore().types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)


def header(ns: int, frame: str = "table"):
    return typestore().types["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def pose_stamped(ns: int, xyz, frame: str = "table"):
    types = typestore().types
    return types["geometry_msgs/msg/PoseStamped"](header=header(ns, frame), pose=types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))


def path_message(stamps, positions):
    return typestore().types["nav_msgs/msg/Path"](
        header=header(int(stamps[0])), poses=[pose_stamped(int(s), p) for s, p in zip(stamps, positions)])


# ---------------------------------------------------------------------- typestore
def test_typestore_registers_the_package_messages_from_msg_files():
    store = typestore()
    assert store is typestore()  # cached
    for path in interface_files("msg"):
        fields = [line.split("#")[0].split() for line in path.read_text().splitlines()]
        names = [f[1] for f in fields if len(f) >= 2]
        registered = store.types[f"motion_primitives_ros/msg/{path.stem}"].__dataclass_fields__
        assert [n for n in registered if n != "__msgtype__"] == names


# ---------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", ["bare.mcap", "folder_bag"])
def test_round_trip_is_exact_to_the_bit(tmp_path, name):
    demos = cartesian_demos() + [
        LabeledDemonstration(**{**d.__dict__, "stamp_ns": d.stamp_ns + 100 * NS}) for d in joint_demos()
    ]
    path = write_dataset(tmp_path / name, demos)
    assert_same(demos, read_demonstrations(path, ["/demonstrations"]))
    assert list_topics(path) == {"/demonstrations": DEMONSTRATION, "/hand/pose": "geometry_msgs/msg/PoseStamped",
                                 "/joint_states": "sensor_msgs/msg/JointState"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no temporary left behind


def test_uncompressed_and_without_stream(tmp_path):
    demos = cartesian_demos(3)
    path = write_dataset(tmp_path / "plain.mcap", demos, compress=False, stream=False)
    assert list_topics(path) == {"/demonstrations": DEMONSTRATION}
    assert_same(demos, read_demonstrations(path))


def test_mcap_is_standard_decoded_by_mcap_ros2(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    demos = cartesian_demos(4)
    path = write_dataset(tmp_path / "std.mcap", demos, rest=0.1)
    counts: dict[str, int] = {}
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        decoded_demos = []
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/demonstrations":
                decoded_demos.append(decoded)
            else:
                assert decoded.header.frame_id == "table"
                assert message.log_time == decoded.header.stamp.sec * NS + decoded.header.stamp.nanosec
    rest = 10  # 0.1 s at 100 Hz, before and after
    assert counts == {"/demonstrations": 4, "/hand/pose": sum(d.trajectory.num_samples + 2 * rest for d in demos)}
    for demo, decoded in zip(demos, decoded_demos):
        assert decoded.id == demo.id and decoded.repetition == demo.repetition
        xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in decoded.path.poses])
        assert np.array_equal(xyz, demo.trajectory.positions)


@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PointStamped"])
@pytest.mark.parametrize("frame", ["", "table", "a_longer_frame_name"])
def test_vectorized_cdr_matches_rosbags(msgtype, frame):
    store, types = typestore(), typestore().types
    rng = np.random.default_rng(3)
    stamps = T0 + rng.integers(0, 10**12, 20)
    positions = rng.normal(size=(20, 3))
    layout = stamped_point_layout(msgtype, frame)
    rows = layout.pack(stamps, positions)
    for ns, xyz, row in zip(stamps, positions, rows):
        if msgtype.endswith("PoseStamped"):
            message = pose_stamped(int(ns), xyz, frame)
        else:
            message = types[msgtype](header=header(int(ns), frame), point=types["geometry_msgs/msg/Point"](
                x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])))
        assert row.tobytes() == bytes(store.serialize_cdr(message, msgtype))
    back_stamps, back_positions = layout.unpack(rows)
    assert np.array_equal(back_stamps, stamps) and np.array_equal(back_positions, positions)


def test_sqlite3_storage_and_path_topic(tmp_path):
    demos = cartesian_demos(3)
    messages = [("/planned", "nav_msgs/msg/Path", d.end_ns, path_message(
        writer_module.sample_stamps_ns(d), d.trajectory.positions)) for d in demos]
    path = write_bag(tmp_path / "sqlite_bag", messages, storage="sqlite3")
    read = read_demonstrations(path)
    assert [d.id for d in read] == ["planned_0000", "planned_0001", "planned_0002"]
    for a, b in zip(demos, read):
        assert b.stamp_ns == a.stamp_ns and b.frame_id == "table"
        assert np.array_equal(a.trajectory.t, b.trajectory.t)
        assert np.array_equal(a.trajectory.positions, b.trajectory.positions)
    db3 = next(path.glob("*.db3"))
    assert len(read_demonstrations(db3)) == 3  # a bare .db3 file too


# ---------------------------------------------------------------------- streams
def test_hand_pose_stream_splits_into_the_movements(tmp_path):
    demos = cartesian_demos(6)
    path = write_dataset(tmp_path / "stream.mcap", demos)
    segments = read_demonstrations(path, "/hand/pose")
    assert len(segments) == len(demos)
    for demo, segment in zip(demos, segments):
        # every segment lies within its movement's rest-padded span and covers the fast part
        first, last = segment.stamp_ns, segment.end_ns
        assert demo.stamp_ns - 100_000_000 <= first <= demo.stamp_ns + 150_000_000
        assert demo.end_ns - 150_000_000 <= last <= demo.end_ns + 100_000_000
        assert segment.frame_id == "table" and segment.trajectory.dim == 3
    # a higher threshold trims more; a long minimum length drops everything
    assert read_demonstrations(path, "/hand/pose", segmentation=Segmentation(speed_threshold=0.2))[0].trajectory.num_samples \
        < segments[0].trajectory.num_samples
    with pytest.raises(BagError, match="empty selection"):
        read_demonstrations(path, "/hand/pose", segmentation=Segmentation(min_length=500))


def test_pause_inside_a_movement_shorter_than_min_pause_is_bridged():
    from motion_primitives_ros.bags import split_at_pauses

    t = np.arange(300) / 100.0
    x = np.concatenate([np.zeros(50), np.linspace(0, 0.2, 50), np.full(10, 0.2),  # 0.1 s stop
                        np.linspace(0.2, 0.4, 50), np.full(140, 0.4)])
    positions = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    assert len(split_at_pauses(t, positions, Segmentation(min_pause=0.3))) == 1
    assert len(split_at_pauses(t, positions, Segmentation(min_pause=0.05, window=0.02))) == 2


def test_point_and_joint_state_streams_with_marker_topics(tmp_path):
    types = typestore().types
    rng = np.random.default_rng(5)
    messages, ns = [], T0
    for movement in range(3):
        for rest_or_move in ("rest", "move", "rest"):
            for k in range(40):
                ns += 10_000_000
                if rest_or_move == "move" and k == 0:
                    messages.append(("/segment", "std_msgs/msg/String", ns - 1, types["std_msgs/msg/String"](data=f"wave{movement}")))
                xyz = rng.normal(0, 1e-4, 3) + (k / 40 if rest_or_move == "move" else 0.0)
                messages.append(("/hand/point", "geometry_msgs/msg/PointStamped", ns,
                                 types["geometry_msgs/msg/PointStamped"](header=header(ns), point=types["geometry_msgs/msg/Point"](
                                     x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])))))
                messages.append(("/joint_states", "sensor_msgs/msg/JointState", ns, types["sensor_msgs/msg/JointState"](
                    header=header(ns, ""), name=["b", "a"], position=np.array([xyz[0], -xyz[0]]),
                    velocity=np.zeros(0), effort=np.zeros(0))))
                if rest_or_move == "move" and k == 39:
                    messages.append(("/segment", "std_msgs/msg/String", ns + 1, types["std_msgs/msg/String"](data="")))
                    messages.append(("/moving", "std_msgs/msg/Bool", ns + 1, types["std_msgs/msg/Bool"](data=False)))
                if rest_or_move == "move" and k == 0:
                    messages.append(("/moving", "std_msgs/msg/Bool", ns - 1, types["std_msgs/msg/Bool"](data=True)))
    messages.sort(key=lambda m: m[2])
    path = write_bag(tmp_path / "streams.mcap", messages)
    by_label = read_demonstrations(path, "/hand/point", segmentation=Segmentation(topic="/segment"))
    assert [d.action for d in by_label] == ["wave0", "wave1", "wave2"]
    assert [d.trajectory.num_samples for d in by_label] == [40, 40, 40]
    by_bool = read_demonstrations(path, "/joint_states", segmentation=Segmentation(topic="/moving"))
    assert [d.trajectory.num_samples for d in by_bool] == [40, 40, 40]
    assert by_bool[0].joint_names == ("b", "a") and by_bool[0].trajectory.dim == 2
    at_pauses = read_demonstrations(path, "/hand/point")
    assert len(at_pauses) == 3
    assert read_demonstrations(path, "/hand/point", segmentation=Segmentation(topic="/segment"),
                               action="wave1")[0].id == "hand_point_seg0001"
    with pytest.raises(BagError, match=r"unknown segmentation topic '/nothing'"):
        read_demonstrations(path, "/hand/point", segmentation=Segmentation(topic="/nothing"))
    with pytest.raises(BagError, match=r"segmentation topic /joint_states has unsupported type sensor_msgs/msg/JointState"):
        read_demonstrations(path, "/hand/point", segmentation=Segmentation(topic="/joint_states"))


# ---------------------------------------------------------------------- selection
def test_auto_detection_and_selection(tmp_path):
    demos = cartesian_demos(6)
    path = write_dataset(tmp_path / "sel.mcap", demos)
    assert [d.id for d in read_demonstrations(path)] == [d.id for d in demos]  # /demonstrations wins
    assert [d.id for d in read_demonstrations(path, action="hide")] == [d.id for d in demos if d.action == "hide"]
    assert [d.id for d in read_demonstrations(path, participant="p02")] == [d.id for d in demos if d.participant == "p02"]
    chosen = [demos[1].id, demos[4].id]
    assert [d.id for d in read_demonstrations(path, ids=chosen)] == chosen
    with pytest.raises(BagError, match=r"ids not in /demonstrations \(or filtered out\): \['nope'\]"):
        read_demonstrations(path, ids=[demos[0].id, "nope"])
    with pytest.raises(BagError, match=r"empty selection: no demonstration on /demonstrations matches action='fly'"):
        read_demonstrations(path, action="fly")
    with pytest.raises(BagError, match=r"empty selection: .* participant='p09'"):
        read_demonstrations(path, action="push", participant="p09")
    # without /demonstrations, a Path topic is preferred over a stream
    messages = [("/a_stream", "geometry_msgs/msg/PoseStamped", T0 + i, pose_stamped(T0 + i, (0, 0, 0))) for i in range(3)]
    messages.append(("/z_path", "nav_msgs/msg/Path", T0 + 10, path_message([T0, T0 + 10**7], [(0, 0, 0), (1, 0, 0)])))
    assert read_demonstrations(write_bag(tmp_path / "pref.mcap", messages))[0].id == "z_path_0000"


# ---------------------------------------------------------------------- bad input
def test_missing_path_and_not_a_bag(tmp_path):
    with pytest.raises(BagError, match=re.escape(f"{tmp_path / 'absent.mcap'}: no such file or folder")):
        read_demonstrations(tmp_path / "absent.mcap")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match=r"notes.txt: not a bag \(expected a rosbag2 folder, a .mcap or a .db3 file\)"):
        read_demonstrations(tmp_path / "notes.txt")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagError, match=r"empty_dir: not a bag \(a rosbag2 folder has a metadata.yaml\)"):
        list_topics(tmp_path / "empty_dir")
    (tmp_path / "garbage.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match=r"garbage.mcap: corrupt or truncated bag \(AnyReaderError: File magic is invalid"):
        read_demonstrations(tmp_path / "garbage.mcap")


def test_truncated_and_corrupt_mcap(tmp_path):
    data = write_dataset(tmp_path / "good.mcap", cartesian_demos(6)).read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=r"cut.mcap: corrupt or truncated bag \(AnyReaderError: File end magic is invalid"):
        read_demonstrations(tmp_path / "cut.mcap")
    damaged = bytearray(data)
    middle = len(damaged) // 2
    damaged[middle:middle + 400] = bytes(400)
    (tmp_path / "damaged.mcap").write_bytes(bytes(damaged))
    with pytest.raises(BagError, match=r"damaged.mcap: corrupt or truncated bag"):
        read_demonstrations(tmp_path / "damaged.mcap")


def test_unknown_topic_and_unsupported_type(tmp_path):
    types = typestore().types
    path = write_bag(tmp_path / "odd.mcap", [("/chatter", "std_msgs/msg/String", T0, types["std_msgs/msg/String"](data="hi"))])
    with pytest.raises(BagError, match=r"odd.mcap: unknown topic '/hand'; topics: /chatter \(std_msgs/msg/String\)"):
        read_demonstrations(path, "/hand")
    with pytest.raises(BagError, match=r"odd.mcap: topic /chatter has unsupported type std_msgs/msg/String; supported: "
                                       r"motion_primitives_ros/msg/Demonstration, nav_msgs/msg/Path"):
        read_demonstrations(path, "/chatter")
    with pytest.raises(BagError, match=r"odd.mcap: no topic of a supported type"):
        read_demonstrations(path)


def _demonstration_bag(tmp_path: Path, name: str, stamps, positions) -> Path:
    demo = cartesian_demos(1)[0]
    types = typestore().types
    message = writer_module._demonstration_message(types, demo, writer_module.sample_stamps_ns(demo))
    message.path.poses = [pose_stamped(int(s), p) for s, p in zip(stamps, positions)]
    return write_bag(tmp_path / name, [("/demonstrations", DEMONSTRATION, T0, message)])


def test_duplicate_and_decreasing_stamps_and_nan(tmp_path):
    stamps = [T0, T0 + 10**7, T0 + 10**7, T0 + 3 * 10**7]
    xyz = np.zeros((4, 3))
    with pytest.raises(BagError, match=r"dup.mcap: topic /demonstrations \(motion_primitives_ros/msg/Demonstration\) "
                                       r"message 0 \(id 'p01_push_0-1_r1'\): t: times must be strictly increasing; "
                                       r"duplicate time 0.01 at index 2"):
        read_demonstrations(_demonstration_bag(tmp_path, "dup.mcap", stamps, xyz))
    with pytest.raises(BagError, match=r"decreasing time"):
        read_demonstrations(_demonstration_bag(tmp_path, "back.mcap", [T0, T0 + 2 * 10**7, T0 + 10**7], xyz[:3]))
    xyz[1, 2] = np.nan
    with pytest.raises(BagError, match=r"nan.mcap: topic /demonstrations .* positions: NaN or inf at index \(1, 2\)"):
        read_demonstrations(_demonstration_bag(tmp_path, "nan.mcap", [T0, T0 + 1, T0 + 2, T0 + 3], xyz))
    # streams
    stream = [("/hand/pose", "geometry_msgs/msg/PoseStamped", T0 + i, pose_stamped(s, (0, 0, 0)))
              for i, s in enumerate([T0, T0 + 10**7, T0 + 10**7])]
    with pytest.raises(BagError, match=r"stream_dup.mcap: topic /hand/pose \(geometry_msgs/msg/PoseStamped\): "
                                       r"non-monotonic stamps: message 2 has a duplicate stamp"):
        read_demonstrations(write_bag(tmp_path / "stream_dup.mcap", stream))
    stream = [("/hand/pose", "geometry_msgs/msg/PoseStamped", T0 + i, pose_stamped(T0 + i * 10**7, (0, np.nan if i == 4 else 0, 0)))
              for i in range(6)]
    with pytest.raises(BagError, match=r"stream_nan.mcap: topic /hand/pose \(geometry_msgs/msg/PoseStamped\): "
                                       r"NaN or inf position in message 4"):
        read_demonstrations(write_bag(tmp_path / "stream_nan.mcap", stream))


def test_writer_refuses_bad_sets_and_leaves_nothing_half_written(tmp_path, monkeypatch):
    demos = cartesian_demos(3)
    with pytest.raises(BagError, match="demos: nothing to write"):
        write_dataset(tmp_path / "x.mcap", [])
    with pytest.raises(BagError, match=r"demos\[3\]: id 'p01_push_0-1_r1' already used by demos\[0\]"):
        write_dataset(tmp_path / "x.mcap", demos + [demos[0]])
    overlapping = [demos[0], LabeledDemonstration(**{**demos[1].__dict__, "stamp_ns": demos[0].stamp_ns + 1})]
    with pytest.raises(BagError, match=r"p02_push_1-1_r1: starts \(with rest\) at .* before p01_push_0-1_r1 ends"):
        write_dataset(tmp_path / "x.mcap", overlapping)
    write_dataset(tmp_path / "x.mcap", overlapping, stream=False)  # fine without the stream
    with pytest.raises(BagError, match=r"x.mcap: exists already"):
        write_dataset(tmp_path / "x.mcap", demos)
    before = sorted(p.name for p in tmp_path.iterdir())

    calls = {"n": 0}
    real = writer_module.stamped_point_layout

    def failing(*args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt  # interrupted in the middle of writing
        return real(*args)

    monkeypatch.setattr(writer_module, "stamped_point_layout", failing)
    for name in ("half.mcap", "half_folder"):
        calls["n"] = 0
        with pytest.raises(KeyboardInterrupt):
            write_dataset(tmp_path / name, demos)
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    monkeypatch.setattr(writer_module, "stamped_point_layout", real)
    write_dataset(tmp_path / "x.mcap", demos[:1], overwrite=True)
    assert [d.id for d in read_demonstrations(tmp_path / "x.mcap")] == [demos[0].id]


def test_labeled_demonstration_validation():
    trajectory = Trajectory([0.0, 0.01], np.zeros((2, 2)))
    with pytest.raises(BagError, match=r"d: trajectory has 2 dimensions but a Cartesian demonstration \(x, y, z\) needs 3"):
        LabeledDemonstration("d", "a", "p", "S", "1,0", "", 1, "table", (), trajectory)
    with pytest.raises(BagError, match=r"d: trajectory has 2 dimensions but 3 joint names needs 3"):
        LabeledDemonstration("d", "a", "p", "S", "1,0", "", 1, "", ("a", "b", "c"), trajectory)
    with pytest.raises(BagError, match=r"repetition: -1 is not a uint32"):
        LabeledDemonstration("d", "a", "p", "S", "1,0", "", -1, "", ("a", "b"), trajectory)
    with pytest.raises(ValueError, match=r"min_pause: 0 must be a positive duration"):
        Segmentation(min_pause=0)
