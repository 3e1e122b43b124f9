"""Depth-corrected mattes on the virtual rig, against the ray tracer with the backdrop at depths never captured."""

from __future__ import annotations

import numpy as np
import pytest

from extraction.depth import FIT_REACH, orientation_flips
from extraction.matte import load_matte
from rigd.evaluate import evaluate_depths, object_mask

pytestmark = pytest.mark.slow

CAPTURED = (0.0, 120.0, 300.0)  # near, third, far
AT = (60.0, 220.0, 450.0)


@pytest.fixture(scope="module")
def lens(tmp_path_factory):
    root = tmp_path_factory.mktemp("lens")
    return (*evaluate_depths("thick-lens", root, captured_mm=CAPTURED, at_mm=AT, spp=8), root)


def test_the_depth_corrected_matte_beats_the_single_depth_matte_where_nothing_was_captured(lens):
    scores, _, _, _ = lens
    for s in scores:
        assert s.corrected_db > s.single_db + 3.0, s
    farthest = max(scores, key=lambda s: s.depth_mm)
    assert farthest.corrected_db >= farthest.single_db + 6.0, farthest
    # A matte captured at the very depth is the bound it approaches.
    assert all(s.corrected_db < s.there_db for s in scores)


def test_each_pixels_connection_agrees_with_the_tracer(lens):
    _, matte, rig, root = lens
    near_mm, far_mm = matte.depth["depths_mm"]
    # Two rays per axis across each pixel: the footprint flips where their order turns over.
    offsets = np.array([[0.2, 0.5], [0.8, 0.5], [0.5, 0.2], [0.5, 0.8]])
    spans = []
    for depth in (near_mm, far_mm):
        hits = rig.at_depth(depth).landings(offsets) * rig.texture_resolution
        spans.append(np.stack([hits[1, ..., 0] - hits[0, ..., 0], hits[3, ..., 1] - hits[2, ..., 1]], axis=-1))
    truth = np.sign(spans[0]) != np.sign(spans[1])
    # Pixels whose rays stay together (within 1.5 texels) at both depths: a footprint, not scattered paths.
    coherent = np.all([(s != 0) & (np.abs(s) < 1.5) for s in spans], axis=0)
    judged = (object_mask(rig) & (matte.beam[0] > 0))[..., None] & coherent
    assert judged.sum() > 300
    assert 0.3 < truth[judged].mean() < 0.7, "the lens flips about half its pixels between these depths"
    # The decision from the three depths' rates, with no user flag.
    A = {depth: load_matte(next((root / f"{depth:g}mm").rglob("matte.npz"))).A[0] for depth in CAPTURED}
    decided = orientation_flips(
        A[near_mm], A[far_mm], reach=FIT_REACH, middle=A[CAPTURED[1]], depths_mm=(near_mm, far_mm, CAPTURED[1]),
        perspective_mm=rig.perspective_mm,
    )  # fmt: skip
    right = (decided == truth)[judged].mean()
    assert right >= 0.99, f"{right:.1%} of the lens's pixels decided as the tracer says"
    # The matte's connections: the decision's, but where the third depth is off the near and far depths'
    # beam (a few rim pixels) that of the beam through the near and third depths.
    stored = ((matte.flip[0] > 0) == truth)[judged].mean()
    assert stored >= 0.98, f"{stored:.1%} of the lens's pixels connected as the tracer says"
