"""sspe.schedule.lr_factor: the step schedule and the warm-up."""

import pytest

from sspe.schedule import lr_factor


def _loop(step, total, milestones, gamma, warmup):  # the schedule written out, one milestone at a time
    factor = 1.0
    for m in milestones:
        if step >= round(m * total):
            factor *= gamma
    return factor * (min(1.0, (step + 1) / warmup) if warmup else 1.0)


def test_paper_milestones():
    factors = [lr_factor(s, 100, (0.5, 0.75, 0.9), 0.1) for s in (0, 49, 50, 74, 75, 89, 90, 99)]
    assert factors == pytest.approx([1, 1, 0.1, 0.1, 0.01, 0.01, 0.001, 0.001])


def test_warm_up():
    # the rate of step s + 1: min(1, (s + 1) / 4) times the milestones (0.5 of 10 steps: step 5)
    assert [lr_factor(s, 10, (0.5,), 0.1, warmup_steps=4) for s in range(7)] == pytest.approx(
        [0.25, 0.5, 0.75, 1.0, 1.0, 0.1, 0.1])
    assert [lr_factor(s, 10, (0.5,), 0.1, warmup_steps=0) for s in (0, 4, 5)] == [1.0, 1.0, 0.1]


@pytest.mark.parametrize("total,milestones,gamma,warmup", [(37, (0.5, 0.75, 0.9), 0.1, 0),
                                                          (120, (0.3, 0.6), 0.5, 25), (7, (), 0.1, 3)])
def test_against_a_plain_loop(total, milestones, gamma, warmup):
    for step in range(total + 2):
        assert lr_factor(step, total, milestones, gamma, warmup) == pytest.approx(
            _loop(step, total, milestones, gamma, warmup), rel=1e-12)


def test_bad_input():
    with pytest.raises(ValueError, match="step >= 0"):
        lr_factor(-1, 10, (0.5,), 0.1)
    with pytest.raises(ValueError, match="total_steps >= 1"):
        lr_factor(0, 0, (0.5,), 0.1)
    with pytest.raises(ValueError, match="warmup_steps >= 0"):
        lr_factor(0, 10, (0.5,), 0.1, warmup_steps=-2)
