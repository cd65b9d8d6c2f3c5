"""Scenario construction of the evaluator against hand-worked cases (paper §4)."""

import numpy as np
import pytest

from motion_primitives_ros.bags.model import LabeledDemonstration
from motion_primitives_ros.evaluation import protocol
from motion_primitives_ros.metrics import human_variance
from motion_primitives_ros.synthetic import point_to_point

START = np.array([0.4, 0.0, 0.02])


def demo(participant, target, repetition, goal, action="push", samples=80, target_object=""):
    trajectory = point_to_point(START, goal, (samples - 1) / 100.0, lift=0.01 * repetition)
    return LabeledDemonstration(
        id=f"{participant}_{action}_{target}_{repetition}", action=action, participant=participant,
        start_label="S", target_label=target, target_object=target_object, repetition=repetition,
        frame_id="table", joint_names=(), trajectory=trajectory)


def cell_goal(label):
    column, row = map(int, label.split(","))
    return np.array([0.1 * column, 0.1 * row, 0.02])


@pytest.fixture()
def demos():
    items = []
    for participant in ("p1", "p2"):
        for label, reps in (("1,0", 3), ("1,1", 3), ("1,2", 3), ("2,1", 2), ("6,3", 3)):
            for r in range(1, reps + 1):
                items.append(demo(participant, label, r, cell_goal(label), samples=70 + 5 * r))
    # p1 only: a movement ending 2 cm from (1,1), and one mirrored about the start's
    # vertical axis... (7,1) is as far from S = (4,0) as (1,1) is, with the same height.
    items.append(demo("p1", "near", 1, cell_goal("1,1") + [0.02, 0.0, 0.0]))
    items.append(demo("p1", "7,1", 1, cell_goal("7,1")))
    return items


def ids(demos, indices):
    return sorted(demos[i].id for i in indices)


def test_triplets_are_the_orthogonally_connected_ones():
    cells = {"1,0": (1, 0), "1,1": (1, 1), "1,2": (1, 2), "2,1": (2, 1), "0,1": (0, 1), "5,5": (5, 5)}
    found = protocol.triplets(cells)
    assert sorted(found) == sorted([("1,0", "1,1", "1,2"), ("0,1", "1,1", "2,1")])
    assert protocol.triplets({"1,0": (1, 0), "1,1": (1, 1), "2,2": (2, 2)}) == []


def test_few_demo_cases_for_one_triplet(demos):
    cases = [c for c in protocol.few_demo_cases(demos) if c.participant == "p1"]
    interpolation = [c for c in cases if c.scenario == "interpolation"]
    extrapolation = [c for c in cases if c.scenario == "extrapolation"]
    assert len(interpolation) == 1 and len(extrapolation) == 2
    case = interpolation[0]
    assert case.target == "1,1"
    assert ids(demos, case.train) == sorted(f"p1_push_{t}_{r}" for t in ("1,0", "1,2") for r in (1, 2, 3))
    assert ids(demos, case.test) == [f"p1_push_1,1_{r}" for r in (1, 2, 3)]
    to_first = next(c for c in extrapolation if c.target == "1,0")
    assert ids(demos, to_first.train) == sorted(f"p1_push_{t}_{r}" for t in ("1,1", "1,2") for r in (1, 2, 3))
    assert ids(demos, to_first.test) == [f"p1_push_1,0_{r}" for r in (1, 2, 3)]


def test_a_corner_of_two_triplets_is_extrapolated_to_from_both():
    # (1,0) ends the column triplet (1,0)-(1,1)-(1,2) and the row triplet (1,0)-(2,0)-(3,0):
    # two fits with the same target, test movements and training-set size, told apart by key.
    labels = ("1,0", "1,1", "1,2", "2,0", "3,0")
    items = [demo("p1", label, r, cell_goal(label)) for label in labels for r in (1, 2)]
    corner = [c for c in protocol.few_demo_cases(items) if c.scenario == "extrapolation" and c.target == "1,0"]
    assert sorted(ids(items, c.train) for c in corner) == [
        sorted(f"p1_push_{t}_{r}" for t in pair for r in (1, 2)) for pair in (("1,1", "1,2"), ("2,0", "3,0"))]
    assert [ids(items, c.test) for c in corner] == [["p1_push_1,0_1", "p1_push_1,0_2"]] * 2
    assert corner[0].key != corner[1].key


def test_participants_are_never_mixed(demos):
    for case in protocol.few_demo_cases(demos) + protocol.many_demo_cases(demos) + protocol.leave_one_out_cases(demos):
        assert {demos[i].participant for i in case.train + case.test} == {case.participant}


def test_many_excludes_the_target_and_its_3cm_neighbourhood(demos):
    cases = {c.target: c for c in protocol.many_demo_cases(demos) if c.participant == "p1"}
    case = cases["1,1"]
    train = set(ids(demos, case.train))
    assert not any("_1,1_" in i for i in train)
    assert "p1_push_near_1" not in train  # ends 2 cm from the target
    assert "p1_push_7,1_1" in train  # other side, same distance: only TP-GMM's frames exclude it
    assert len(train) == 3 + 3 + 2 + 3 + 1  # 1,0 + 1,2 + 2,1 + 6,3 + 7,1
    framed = {c.target: c for c in protocol.many_demo_cases(demos, frames=True) if c.participant == "p1"}["1,1"]
    assert "p1_push_7,1_1" not in set(ids(demos, framed.train))
    # (1,0) is 30.0 cm from S, (1,1) 31.6 cm: within 3 cm in the frames, so it goes too.
    assert set(ids(demos, framed.train)) == train - {"p1_push_7,1_1"} - {f"p1_push_1,0_{r}" for r in (1, 2, 3)}
    # Far targets keep the 2 cm neighbour of (1,1) in their training set.
    assert "p1_push_near_1" in set(ids(demos, cases["6,3"].train))


def test_bowl_objects_at_the_same_grid_point_are_different_targets():
    items = [demo("p1", "1,1", r, cell_goal("1,1") + [0, 0, h], action="put_on_top", target_object=obj)
             for obj, h in (("bowl_low", 0.03), ("bowl_high", 0.09)) for r in (1, 2)]
    keys = {protocol.target_key(d) for d in items}
    assert keys == {"1,1|bowl_low", "1,1|bowl_high"}


def test_reconstruction_and_leave_one_out_cases(demos):
    reconstruction = protocol.reconstruction_cases(demos)
    assert len(reconstruction) == len(demos) and all(c.train == c.test for c in reconstruction)
    loo = [c for c in protocol.leave_one_out_cases(demos) if c.participant == "p2"]
    assert len(loo) == 14
    for case in loo:
        assert case.test[0] not in case.train and len(case.train) == 13


def test_grid_detection():
    assert protocol.grid_cell("1,2") == (1, 2) and protocol.grid_cell(" 3 , 0 ") == (3, 0)
    assert protocol.grid_cell("S") is None and protocol.grid_cell("shape_07") is None


def test_human_variance_pairs_every_repetition_pair_once(demos):
    cases = [c for c in protocol.few_demo_cases(demos) if c.participant == "p1"]
    values = protocol.human_variance_pairs(demos, cases)
    assert len(values) == 3 * 3  # three distinct test targets with 3 repetitions each
    group = [d for d in demos if d.participant == "p1" and d.target_label == "1,1"]
    expected = human_variance(group[0].trajectory, group[1].trajectory)  # 75 vs 80 samples: down-sampled
    assert expected in values and group[0].trajectory.num_samples != group[1].trajectory.num_samples


def test_many_uses_the_start_as_the_target_of_actions_back_to_s():
    """take_down & co. start at the target and all end at S: the 3 cm exclusion must look
    at where they start, or it would exclude every movement of the action."""
    def back(target, repetition, start):
        return LabeledDemonstration(
            id=f"p1_take_down_{target}_{repetition}", action="take_down", participant="p1",
            start_label=target, target_label=target, target_object="", repetition=repetition,
            frame_id="table", joint_names=(), trajectory=point_to_point(start, START, 0.8))

    items = [back(t, r, cell_goal(t)) for t in ("1,0", "1,1", "2,2") for r in (1, 2)]
    items.append(back("x", 1, cell_goal("1,0") + [0.0, 0.08, 0.0]))  # starts 2 cm from (1,1)
    np.testing.assert_array_equal(protocol.target_point(items[0]), cell_goal("1,0"))
    cases = {c.target: c for c in protocol.many_demo_cases(items)}
    assert sorted(ids(items, cases["1,1"].train)) == sorted(d.id for d in items[:2] + items[4:6])
    assert len(cases["1,0"].train) == 2 + 2 + 1


def test_leave_one_out_human_variance_pairs_the_movements_of_each_action(demos):
    cases = [c for c in protocol.leave_one_out_cases(demos) if c.participant == "p2"]
    assert len(protocol.human_variance_pairs(demos, cases)) == 14 * 13 // 2
