import numpy as np
import pytest

from calibration.plan import calibration_plan
from envmatte.errors import UsageError
from extraction.patterns import GREEN, MAGENTA


def test_the_plan_brackets_the_reference_grey_ramp_and_shows_every_face_its_colours():
    plan = calibration_plan(["back", "left", "right"], exposure_s=0.01, greys=5, stops=3)
    assert len({s.key for s in plan}) == len(plan)
    bracket = sorted({s.exposure_s for s in plan if s.face == "back"})
    assert bracket[0] == pytest.approx(0.01 / 8) and bracket[-1] == pytest.approx(0.01 * 8)
    # the exposure ratios are not all powers of one number (else the response is ambiguous)
    ratios = np.log(np.divide(bracket[1:], bracket[:-1]))
    assert ratios.max() / ratios.min() == pytest.approx(np.log(1.5) / np.log(4 / 3))
    for t in bracket:
        greys = sorted(s.level for s in plan if s.face == "back" and s.exposure_s == t and s.name.startswith("grey"))
        assert greys == [(v, v, v) for v in np.linspace(0, 1, 5)]
    for face in ("left", "right"):
        assert {s.exposure_s for s in plan if s.face == face} == {0.01}
        levels = {s.name: s.level for s in plan if s.face == face}
        assert levels["red"] == (1, 0, 0) and levels["stripe-0"] == MAGENTA and levels["stripe-1"] == GREEN
        assert len(levels) == 5 + 3 + 2


@pytest.mark.parametrize(
    "faces, options, message",
    [
        ([], {}, "faces"),
        (["a", "a"], {}, "distinct"),
        (["a"], {"exposure_s": 0}, "positive"),
        (["a"], {"greys": 2}, "greys"),
    ],
)
def test_a_bad_plan_request_is_refused(faces, options, message):
    with pytest.raises(UsageError, match=message):
        calibration_plan(faces, **{"exposure_s": 0.01, **options})
