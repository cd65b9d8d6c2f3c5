"""TP-GMM: frames, parameter counts, interpolation from 6 demos, exact boundaries, filter."""

import itertools
import json

import numpy as np
import pytest

from motion_primitives_ros import make_encoder, model_from_dict
from motion_primitives_ros.encoders.tpgmm import task_frames
from motion_primitives_ros.filtering import low_pass
from motion_primitives_ros.metrics import endpoint_error, human_variance, rmse
from motion_primitives_ros.synthetic import TABLE_START, repetitions


def interpolation_case(seed):
    rng = np.random.default_rng(seed)
    goals = [TABLE_START + np.array([-0.1, y, 0.0]) for y in (0.1, 0.2, 0.3)]
    outer_a, target, outer_b = (repetitions(TABLE_START, goal, 3, rng) for goal in goals)
    return outer_a + outer_b, target


def test_frames_put_the_other_end_in_the_yz_plane():
    starts = np.array([[0.4, 0.0, 0.02], [0.0, 0.0, 0.0], [0.1, 0.1, 0.1]])
    goals = np.array([[0.1, 0.3, 0.05], [0.0, 0.0, 0.2], [0.1, 0.1, 0.1]])  # generic, vertical, start = goal
    rotations, origins = task_frames(starts, goals)
    local_goal = np.einsum("bji,bj->bi", rotations[:, 0], goals - starts)
    local_start = np.einsum("bji,bj->bi", rotations[:, 1], starts - goals)
    assert abs(local_goal[0, 0]) < 1e-15 and local_goal[0, 1] > 0 and abs(local_start[0, 0]) < 1e-15
    assert np.array_equal(rotations[1:], np.broadcast_to(np.eye(3), (2, 2, 3, 3)))  # degenerate: table axes
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, 2, 3), np.broadcast_to(np.eye(3), (3, 2, 3, 3)), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0)


@pytest.mark.parametrize("k", [3, 8])
def test_parameter_count_is_29k_minus_1(k):
    demos, _ = interpolation_case(0)
    assert make_encoder("tpgmm", k).fit(demos).num_parameters == 29 * k - 1


def test_interpolation_beats_human_variance_and_exact_boundaries_hit_the_ends():
    demos, targets = interpolation_case(1)
    variance = np.median([human_variance(a, b) for a, b in itertools.combinations(targets, 2)])
    plain = make_encoder("tpgmm", 7).fit(demos)
    exact = make_encoder("tpgmm", 7, exact_boundaries=True).fit(demos)
    for model, bound in ((plain, 5e-3), (exact, 1e-6)):
        generated = [model.generate(o.start, o.goal, num_samples=o.num_samples) for o in targets]
        assert np.median([rmse(g, o) for g, o in zip(generated, targets)]) < variance
        assert np.median([endpoint_error(g, o) for g, o in zip(generated, targets)]) < bound
        assert generated[0].covariances.shape == (targets[0].num_samples, 3, 3)
        assert np.linalg.eigvalsh(generated[0].covariances).min() > 0


def test_degenerate_tasks_generate_finite_trajectories():
    demos, _ = interpolation_case(2)
    model = make_encoder("tpgmm", 5).fit(demos)
    for goal in (TABLE_START, TABLE_START + np.array([0, 0, 0.1])):
        assert np.all(np.isfinite(model.generate(TABLE_START, goal).positions))


def test_low_pass_is_zero_phase_and_removes_high_frequencies():
    t = np.arange(200) / 100.0
    slow, fast = np.sin(2 * np.pi * 0.5 * t), 0.1 * np.sin(2 * np.pi * 20 * t)
    filtered = low_pass(t, np.column_stack([slow + fast]), 3.0)[:, 0]
    assert np.max(np.abs(filtered - slow)[20:-20]) < 0.01  # no lag, 20 Hz gone
    assert np.array_equal(low_pass(t, slow, 60.0), slow)  # above Nyquist: unchanged


def test_json_round_trip_is_exact():
    demos, targets = interpolation_case(3)
    model = make_encoder("tpgmm", 4).fit(demos)
    restored = model_from_dict(json.loads(json.dumps(model.to_dict())))
    args = (targets[0].start, targets[0].goal)
    assert np.array_equal(restored.generate(*args).positions, model.generate(*args).positions)
