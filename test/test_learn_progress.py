"""Learn progress and cancellation, without ROS: the encoders' safe points and the service's stages."""

from __future__ import annotations

import pytest

from motion_primitives_ros import make_encoder
from motion_primitives_ros.encoders import ENCODERS
from motion_primitives_ros.resources import bags_dir
from motion_primitives_ros.service import (
    LEARN_STAGES, LearnCancelled, LearnProgress, LearnRequest, MotionPrimitivesService, ServiceSettings,
)
from motion_primitives_ros.synthetic import human_like_set

SAMPLE_BAG = str(bags_dir() / "sample_synth.mcap")


class Stop(Exception):
    """Raised by a progress callback in these tests."""


@pytest.fixture(scope="module")
def demos():
    return human_like_set(3, seed=2)


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_every_encoder_fit_takes_a_progress_callback(name, demos):
    """fit(..., progress=) is accepted everywhere; reports are fractions in [0, 1] with a detail."""
    reports = []
    model = make_encoder(name, 3).fit(demos[:2], progress=lambda fraction, detail: reports.append((fraction, detail)))
    assert model.num_parameters > 0
    assert all(0.0 <= fraction <= 1.0 and isinstance(detail, str) and detail for fraction, detail in reports)
    if name in ("tbgmr", "tpgmm"):
        assert reports and reports[0][1].startswith("EM iteration 1 of at most")
    if name == "seds":
        attempts = make_encoder("seds", 3).restarts_for(2) + 1
        assert reports[0] == (0.0, f"attempt 1 of {attempts}, optimizer iteration 0")


@pytest.mark.parametrize("name", ["tbgmr", "tpgmm", "seds"])
def test_an_exception_from_progress_stops_the_fit_where_it_is_raised(name, demos):
    """The callback's exception leaves fit() at the safe point: after exactly the reports it allowed."""
    calls = []

    def stop_at_the_third(fraction: float, detail: str) -> None:
        calls.append(detail)
        if len(calls) == 3:
            raise Stop(detail)

    with pytest.raises(Stop):
        make_encoder(name, 3).fit(demos[:2], progress=stop_at_the_third)
    assert len(calls) == 3


@pytest.fixture
def service(tmp_path):
    return MotionPrimitivesService(ServiceSettings(model_dir=tmp_path / "models", allowed_bag_dirs=None))


def _request(encoder: str, num_kernels: int, model_id: str = "") -> LearnRequest:
    return LearnRequest(bag_path=SAMPLE_BAG, encoder=encoder, num_kernels=num_kernels, action="put_on_top",
                        participant="p01", model_id=model_id)


def test_learn_reports_its_stages_in_order_with_a_rising_fraction(service):
    """reading → fitting (every EM iteration) → storing, fractions rising from 0 to the storing share."""
    reports: list[LearnProgress] = []
    answer = service.learn(_request("tbgmr", 4), reports.append)
    assert answer.success, answer.message
    stages = [report.stage for report in reports]
    assert stages[0] == "reading" and stages[-1] == "storing"
    assert [stage for i, stage in enumerate(stages) if i == 0 or stages[i - 1] != stage] == list(LEARN_STAGES)
    fractions = [report.fraction for report in reports]
    assert fractions == sorted(fractions) and fractions[0] == 0.0
    assert reports[-1].fraction == pytest.approx(LEARN_STAGES["fitting"])
    assert sum(report.detail.startswith("EM iteration") for report in reports) >= 2


def test_a_cancel_during_a_seds_fit_stores_nothing_and_the_service_keeps_serving(service):
    """LearnCancelled at an optimizer iteration: success false, 'cancelled', no model, no file."""
    fitting = []

    def cancel_in_the_fit(report: LearnProgress) -> None:
        if report.stage == "fitting" and "optimizer iteration 5" in report.detail:
            fitting.append(report)
            raise LearnCancelled("by the test")

    answer = service.learn(_request("seds", 3, "cancelled_seds"), cancel_in_the_fit)
    assert not answer.success and answer.model is None
    assert answer.message == "cancelled: by the test; nothing was stored"
    assert len(fitting) == 1
    assert service.store.ids() == [] and not list(service.store.folder.glob("*"))
    follow_up = service.learn(_request("dmp", 5, "after_cancel"))
    assert follow_up.success, follow_up.message
    assert service.store.ids() == ["after_cancel"]


def test_a_cancel_at_the_storing_stage_stores_nothing(service):
    """The storing report comes before the save: cancelling there leaves model_dir empty."""
    def cancel_at_storing(report: LearnProgress) -> None:
        if report.stage == "storing":
            raise LearnCancelled()

    answer = service.learn(_request("dmp", 5, "not_stored"), cancel_at_storing)
    assert not answer.success and answer.message == "cancelled; nothing was stored"
    assert service.store.ids() == []


def _fields(text: str, name: str) -> list:
    from rosbags.typesys import get_types_from_msg

    text = text.replace("\nModelInfo ", "\nmotion_primitives_ros/ModelInfo ")
    return get_types_from_msg(text, name)[name][1]


def test_the_learn_action_has_the_learn_service_fields():
    """action/Learn: goal = srv/Learn request, result = its response (names and types); feedback as documented."""
    from motion_primitives_ros.resources import share_dir

    request, response = (share_dir() / "srv" / "Learn.srv").read_text(encoding="utf-8").split("\n---\n")
    goal, result, feedback = (share_dir() / "action" / "Learn.action").read_text(encoding="utf-8").split("\n---\n")
    assert _fields(goal, "p/msg/G") == _fields(request, "p/msg/G")
    assert _fields(result, "p/msg/R") == _fields(response, "p/msg/R")
    assert [field[0] for field in _fields(feedback, "p/msg/F")] == ["stage", "progress", "detail"]
