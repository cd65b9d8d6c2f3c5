import numpy as np
import pytest

from motion_primitives_ros import Trajectory, TrajectoryError
from motion_primitives_ros.metrics import endpoint_error, human_variance, rmse, summarize
from motion_primitives_ros.trajectory import interpolate


def line(n=11, dim=3, duration=1.0):
    t = np.linspace(0.0, duration, n)
    return Trajectory(t, np.outer(t, np.arange(1, dim + 1)))


def test_arrays_are_private_read_only_copies():
    t = np.linspace(0, 1, 5)
    x = np.zeros((5, 2))
    trajectory = Trajectory(t, x)
    t[0] = -1.0
    x[0, 0] = 9.0
    assert trajectory.t[0] == 0.0 and trajectory.positions[0, 0] == 0.0
    with pytest.raises(ValueError):
        trajectory.positions[0, 0] = 1.0


def test_one_dimensional_positions_become_a_column():
    trajectory = Trajectory([0.0, 0.5, 1.0], [1.0, 2.0, 3.0])
    assert trajectory.positions.shape == (3, 1) and trajectory.dim == 1


@pytest.mark.parametrize(
    "t, x, message",
    [
        ([0.0, 1.0, 1.0], np.zeros((3, 2)), "t: times must be strictly increasing; duplicate time 1.0 at index 2"),
        ([0.0, 2.0, 1.0], np.zeros((3, 2)), "t: times must be strictly increasing; decreasing time 1.0 at index 2"),
        ([0.0, 1.0, 2.0], [[0, 0], [np.nan, 0], [0, 0]], "positions: NaN or inf at index (1, 0)"),
        ([0.0, np.inf, 2.0], np.zeros((3, 2)), "t: NaN or inf at index (1,)"),
        ([0.0, 1.0, 2.0], np.zeros((2, 2)), "positions: 2 samples but t has 3"),
        ([0.0], np.zeros((1, 2)), "t: at least 2 samples are needed, got 1"),
        ([[0.0, 1.0]], np.zeros((2, 2)), "t: expected a 1-D array, got shape (1, 2)"),
        ([0.0, 1.0], np.zeros((2, 2, 2)), "positions: expected a 2-D array, got shape (2, 2, 2)"),
        ([0.0, 1.0], [["a", "b"], ["c", "d"]], "positions: not numeric"),
    ],
)
def test_invalid_data_is_rejected_with_the_field_named(t, x, message):
    with pytest.raises(TrajectoryError) as error:
        Trajectory(t, x)
    assert str(error.value).startswith(message)


def test_covariances_shape_is_checked():
    with pytest.raises(TrajectoryError, match=r"covariances: expected shape \(3, 2, 2\), got \(3, 2\)"):
        Trajectory([0, 1, 2], np.zeros((3, 2)), np.zeros((3, 2)))


def test_require_samples_names_the_reason():
    with pytest.raises(TrajectoryError, match="positions: 5 samples, but dmp with K = 11 needs at least 12"):
        line(5).require_samples(12, "dmp with K = 11")


def test_properties_and_derivatives():
    trajectory = line(101, dim=2, duration=2.0)
    assert trajectory.duration == 2.0
    assert trajectory.sample_period == pytest.approx(0.02)
    np.testing.assert_allclose(trajectory.velocities(), np.tile([1.0, 2.0], (101, 1)), atol=1e-12)
    np.testing.assert_allclose(trajectory.accelerations(), 0.0, atol=1e-9)
    np.testing.assert_array_equal(trajectory.start, [0.0, 0.0])
    np.testing.assert_array_equal(trajectory.goal, [2.0, 4.0])


def test_resample_keeps_the_span_and_interpolates_linearly():
    trajectory = Trajectory([0.0, 1.0, 3.0], [[0.0], [1.0], [5.0]])
    resampled = trajectory.resample(4)
    np.testing.assert_allclose(resampled.t, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(resampled.positions[:, 0], [0.0, 1.0, 3.0, 5.0])
    np.testing.assert_allclose(interpolate(trajectory.t, trajectory.positions, [-1.0, 4.0])[:, 0], [0.0, 5.0])


def test_rmse_and_endpoint_error_match_the_paper_definitions():
    observed = np.zeros((4, 3))
    generated = np.zeros((4, 3))
    generated[:, 0] = [0.0, 3.0, 0.0, 4.0]
    assert rmse(generated, observed) == pytest.approx(np.sqrt((9 + 16) / 4))
    assert endpoint_error(generated, observed) == pytest.approx(4.0)
    with pytest.raises(TrajectoryError, match="shapes"):
        rmse(generated[:3], observed)


def test_human_variance_downsamples_the_longer_repetition():
    short = Trajectory(np.linspace(0, 1, 3), [[0.0], [1.0], [2.0]])
    long = Trajectory(np.linspace(0, 1, 5), [[0.0], [0.5], [1.0], [1.5], [3.0]])
    # long resampled to 3 samples in its own time: [0, 1, 3] -> RMS of [0, 0, 1]
    expected = np.sqrt(1.0 / 3.0)
    assert human_variance(short, long) == pytest.approx(expected)
    assert human_variance(long, short) == pytest.approx(expected)


def test_summarize_gives_median_and_quartiles_of_finite_values():
    summary = summarize([1.0, 2.0, 3.0, 4.0, 5.0, float("nan")])
    assert summary == {"n": 5, "median": 3.0, "q1": 2.0, "q3": 4.0}
    assert summarize([])["n"] == 0
