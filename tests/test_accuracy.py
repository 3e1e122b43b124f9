"""Accuracy of the whole chain against the ray-traced ground truth.

Each scene is captured on the virtual rig (16-bit frames through a gamma
camera, stored and read back), extracted, and composited over new
environments that were never shown during capture; the ground truth is the
simulator's own light transport shown those environments. The traditional
alpha matte from the same photographs is the baseline.
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.virtual.backgrounds import SMOOTH
from drivers.virtual.scenes import scene_names
from compositing.composite import Compositor
from compositing.slant import slanted
from rigd.evaluate import environments, evaluate_scene, finer, footprint_correlation, object_mask, psnr, truth

from .conftest import ACCURACY

REFRACTIVE = ("glass-sphere", "magnifier", "glass-cylinder", "tinted-glasses", "rough-glass")
RESOLUTION = 64


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """``evaluated(scene) -> (scores, matte, rig)``, each scene captured and extracted once."""
    cache = {}

    def run(scene: str):
        if scene not in cache:
            scores, matte, rig = evaluate_scene(scene, tmp_path_factory.mktemp(scene), resolution=RESOLUTION, spp=16)
            ACCURACY[scene] = scores
            cache[scene] = scores, matte, rig
        return cache[scene]

    return run


pytestmark = pytest.mark.slow


@pytest.mark.parametrize("scene", scene_names())
def test_every_scene_is_scored_over_smooth_and_high_frequency_backgrounds(evaluated, scene):
    scores, _, _ = evaluated(scene)
    names = {s.background for s in scores}
    assert set(SMOOTH) <= names and "checker" in names
    assert all(np.isfinite(s.matte_db) and np.isfinite(s.alpha_db) for s in scores)


@pytest.mark.parametrize("scene", REFRACTIVE + ("mirror",))
def test_environment_matte_beats_alpha_by_6_db_on_refracting_and_reflecting_scenes(evaluated, scene):
    scores, _, _ = evaluated(scene)
    for s in scores:
        assert s.gain_db >= 6.0, f"{scene} over {s.background}: {s.matte_db:.1f} dB vs alpha {s.alpha_db:.1f} dB"


def test_glass_sphere_reaches_30_db_over_smooth_backgrounds(evaluated):
    scores, _, _ = evaluated("glass-sphere")
    for s in scores:
        if s.background in SMOOTH:
            assert s.matte_db >= 30.0, f"{s.background}: {s.matte_db:.1f} dB"


def test_the_glass_spheres_slanted_rims_composite_over_the_checker_as_their_streaks(evaluated):
    """The rims' grazing refraction is a streak along the radius, diagonal on most of the rim: its boxes split
    along the diagonal their neighbours give (compositing.slant) score 2 dB or more above the boxes themselves
    over the checker, whose squares are two texels (26.2 dB at the start)."""
    scores, matte, rig = evaluated("glass-sphere")
    env = environments(rig.faces, rig.texture_resolution)["checker"]
    fine = finer(env)
    boxes = Compositor(matte, {f: t.shape[:2] for f, t in fine.items()}, slant=False)(fine)
    box_db = psnr(boxes, truth(rig, env), object_mask(rig))
    (checker,) = (s.matte_db for s in scores if s.background == "checker")
    assert checker >= 28.5 and checker >= box_db + 2.0, f"slanted {checker:.1f} dB, boxes {box_db:.1f} dB"


def test_the_neighbours_give_the_diagonal_of_the_spheres_traced_footprints(evaluated):
    """Where a backdrop box is split, its diagonal is the one the tracer's footprint lies along, and the
    footprints split are slanted (a traced correlation of 0.62 at the median)."""
    _, matte, rig = evaluated("glass-sphere")
    split = slanted(matte)
    halves = split.A2[0, ..., 1] > split.A2[0, ..., 0]
    down = split.A2[0, ..., 2] > split.A[0, ..., 2]  # the second half below the first: top left to bottom right
    rho = footprint_correlation(rig, "back")
    assert halves.sum() >= 200
    assert np.mean((rho > 0)[halves] == down[halves]) >= 0.95
    assert np.median(np.abs(rho[halves])) >= 0.5


def test_opaque_diffuse_object_comes_out_as_plain_alpha(evaluated):
    scores, matte, rig = evaluated("diffuse")
    inside = object_mask(rig)
    R = np.abs(matte.R).max(axis=-1)  # (m, H, W)
    assert np.quantile(R[:, inside], 0.99) < 0.05, "more than 1% of the object's pixels carry R >= 0.05"
    assert R[:, inside].mean() < 0.01
    # and the matte is then as good as the plain alpha composite
    for s in scores:
        assert s.matte_db >= s.alpha_db - 1.0, f"{s.background}: {s.matte_db:.1f} dB vs alpha {s.alpha_db:.1f} dB"


def test_mirror_pixels_take_their_light_from_the_left_sidedrop(evaluated):
    _, matte, rig = evaluated("mirror")
    solid = rig.transport.coverage > 0.99
    left = matte.R[matte.face_index("left")].mean(axis=-1)
    back = matte.R[matte.face_index("back")].mean(axis=-1)
    assert np.median(left[solid]) > 0.8
    assert np.median(back[solid]) < 0.02


@pytest.mark.parametrize("scene", ("glass-sphere", "magnifier", "mirror", "tinted-glasses", "rough-glass"))
def test_residual_flags_the_pixels_where_the_box_model_fails(evaluated, scene):
    """The confidence map is worth keeping: high-residual pixels composite worst."""
    from compositing.composite import composite
    from rigd.evaluate import environments, finer

    _, matte, rig = evaluated(scene)
    mask = object_mask(rig)
    env = environments(rig.faces, rig.texture_resolution)["blobs"]
    error = ((composite(matte, finer(env)) - rig.ground_truth(env)) ** 2).mean(axis=-1)[mask]
    order = np.argsort(matte.residual.sum(axis=0)[mask])
    worst, best = order[-len(order) // 10 :], order[: len(order) // 2]
    # Where every pixel composites above 50 dB (the mirror), the residual has nothing left to flag.
    assert error[worst].mean() > 1.5 * error[best].mean() or error[worst].mean() < 1e-5


def test_a_noisy_camera_raises_the_coverage_threshold_instead_of_covering_the_background(tmp_path):
    """Where the method would fail: noise above eps would mark every pixel covered and bake noise into the matte."""
    from compositing.composite import composite
    from drivers.virtual.camera import VirtualCamera
    from drivers.virtual.rig import VirtualRig
    from extraction.patterns import PatternSequence
    from rigd.evaluate import environments, psnr, score
    from rigd.extract import alpha_baseline, extract_session
    from rigd.simulate import simulate_session

    rig = VirtualRig("glass-sphere", resolution=RESOLUTION, spp=16, camera=VirtualCamera(noise=0.02, gamma=2.2))
    session = simulate_session(rig, tmp_path / "s", sequence=PatternSequence(RESOLUTION))
    matte = extract_session(session)  # the default eps, 0.03, is below this camera's noise
    # The camera clips at its black and white, and the solids sit there, so the noise reads low;
    # the threshold still rises well above eps.
    assert matte.meta["coverage"]["threshold"] > 0.045
    inside = object_mask(rig)
    assert abs((matte.alpha > 0).mean() - inside.mean()) < 0.03
    env = environments(rig.faces, rig.texture_resolution)["sky"]
    assert psnr(composite(matte, env), rig.ground_truth(env), ~inside) > 45.0  # the background is left alone
    for s in score(rig, matte, alpha_baseline(session))[0]:
        assert s.gain_db >= 6.0, f"{s.background}: {s.matte_db:.1f} dB vs alpha {s.alpha_db:.1f} dB"
