"""From the photographs of a calibration plan to a :class:`PhotometricCalibration`, and back to light.

1. The camera's inverse response per channel, from the reference face's grey
   ramp photographed through the exposure bracket
   (:func:`calibration.response.recover_response`).
2. White balance: each channel's table is scaled so that the reference face's
   white minus black averages 1 over the face at the base exposure.
3. Cross-talk: column ``p`` of the matrix is the linearised photograph of
   primary ``p`` minus that of black, averaged over the face; with white equal
   to the sum of the primaries its rows sum to 1.
4. Per face, un-mixed: the grey ramp gives the monitor's gamma and black
   level (:func:`fit_monitor`), the stripe shots the patterns' linear colours.
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import datetime, timezone

import numpy as np

from calibration.photometry import TableResponse, even_pixels, linearize
from calibration.plan import PRIMARIES, Shot, grey_name
from calibration.response import recover_response, scaled
from calibration.stored import MonitorCalibration, PhotometricCalibration
from envmatte.errors import CalibrationError

Photos = Mapping[Shot, np.ndarray]
#: The monitor gammas :func:`fit_monitor` scans; a fit at either end is no monitor's.
GAMMA_RANGE = (0.3, 6.0)


def fit_monitor(levels: np.ndarray, light: np.ndarray) -> tuple[float, float, float]:
    """Fit ``light = white * (black + (1 - black) * levels ** gamma)``.

    For a given gamma the model is linear in ``white * black`` and
    ``white * (1 - black)``; gamma is found by a coarse scan and a golden-section
    refinement of the squared error.

    Parameters
    ----------
    levels : ndarray of shape (N,)
        Drive values in [0, 1], N >= 3.
    light : ndarray of shape (N,)
        Measured linear light.

    Returns
    -------
    (gamma, black, white) : floats
        ``black`` is the light at drive 0 as a fraction of ``white``, the light at drive 1.

    Examples
    --------
    >>> v = np.linspace(0, 1, 6)
    >>> [round(x, 4) for x in fit_monitor(v, 0.5 * (0.01 + 0.99 * v ** 2.2))]
    [2.2, 0.01, 0.5]
    """
    v, y = np.asarray(levels, np.float64), np.asarray(light, np.float64)

    def solve(gamma: float) -> tuple[float, np.ndarray]:
        a = np.stack([np.ones_like(v), v**gamma], axis=1)
        coef = np.linalg.lstsq(a, y, rcond=None)[0]
        return float(np.sum((a @ coef - y) ** 2)), coef

    scan = np.linspace(*GAMMA_RANGE, 115)
    best = int(np.argmin([solve(g)[0] for g in scan]))
    lo, hi = scan[max(best - 1, 0)], scan[min(best + 1, len(scan) - 1)]
    ratio = (np.sqrt(5) - 1) / 2
    for _ in range(60):
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        lo, hi = (lo, b) if solve(a)[0] < solve(b)[0] else (a, hi)
    gamma = (lo + hi) / 2
    offset, span = solve(gamma)[1]
    white = offset + span
    return float(gamma), float(offset / white), float(white)


def _need(photos: Photos, face: str, name: str, exposure_s: float) -> np.ndarray:
    for shot, image in photos.items():
        if shot.face == face and shot.name == name and np.isclose(shot.exposure_s, exposure_s, rtol=1e-9):
            return image
    raise CalibrationError(f"the calibration lacks shot {Shot(face, name, (0, 0, 0), exposure_s).key}; take it again")


#: The reference face's black may read below zero by this fraction of its white (noise), no more.
BLACK_FLOOR = -0.05
#: The reference face's white at the base exposure may clip in this fraction of its pixels, no more.
WHITE_CLIPPED = 0.01


def clipped_fractions(photos: Photos, clip: np.ndarray) -> dict[str, float]:
    """Per shot key, the fraction of pixels at or above ``clip`` (per channel, ``(3,)``) in any channel."""
    return {s.key: float(np.mean(np.any(np.asarray(im) >= clip, axis=-1))) for s, im in photos.items()}


def _check_reference(face: str, photos: Photos, base: float, ends: tuple[str, str], mask: np.ndarray,
                     tables, mean: Mapping[str, np.ndarray]) -> None:
    """Refuse a response that the reference face's own black and white contradict.

    Its white must not clip at the base exposure (sessions use it), and its
    black, linearised, must not read far below zero: a table whose toe the
    bracket did not reach extends its first segment down to the black, and a
    steep one turns a dark pixel into a large negative light, so that every
    channel's white balance is off by that much.
    """
    white = _need(photos, face, ends[1], base)[mask]
    black = _need(photos, face, ends[0], base)[mask]
    for c, (name, table) in enumerate(zip("RGB", tables)):
        clipped = float(np.mean(white[:, c] >= table.clip))
        if clipped > WHITE_CLIPPED:
            raise CalibrationError(
                f"face {face}: its white clips in camera channel {name} at the base exposure "
                f"({100 * clipped:.0f}% of its pixels): lower the camera's exposure (sessions use it too) "
                "and calibrate again"
            )
        ratio = mean[ends[0]][c] / (mean[ends[1]][c] - mean[ends[0]][c])
        if not ratio >= BLACK_FLOOR:
            raise CalibrationError(
                f"face {face}: its black reads {ratio:+.2f} of its white in camera channel {name}: the bracket "
                f"does not determine the response near black (its table starts at stored value "
                f"{table.valid[0]:.0f}, the face's black is at {np.median(black[:, c]):.0f}); photograph more "
                "stops or grey steps (the plan's stops, greys), or use a camera with more pixels on the backdrop"
            )


def face_mask(white: np.ndarray, black: np.ndarray) -> np.ndarray:
    """Pixels that see the face: white minus black above a quarter of its bright end."""
    d = (white - black).mean(axis=-1)
    return d > 0.25 * np.percentile(d, 99)


def calibrate(
    photos: Photos,
    *,
    profile_hash: str,
    masks: Mapping[str, np.ndarray] | None = None,
    created: datetime | None = None,
    **options,
) -> PhotometricCalibration:
    """Make a photometric calibration from the photographs of :func:`calibration.plan.calibration_plan`.

    Parameters
    ----------
    photos : mapping of Shot to ndarray of shape (H, W, 3), uint8 or uint16
        Every shot of the plan, in plan order (the reference face's bracket first).
    profile_hash : str
        Hash of the rig profile the calibration is made for.
    masks : mapping of face name to ndarray of shape (H, W), bool, optional
        The pixels that see each face; by default those whose white is well
        above their black.
    created : datetime, optional
        Time stamp (UTC); now by default.
    **options
        Passed to :func:`calibration.response.recover_response`.

    Raises
    ------
    CalibrationError
        Naming a missing shot; when the photographs cannot determine the
        response (too few unclipped points, the reference face's white
        clipped at the base exposure or its black read far below zero) or a
        monitor's (a ramp that fits no gamma); when the primaries cannot be
        un-mixed. The message says what to change: exposure, plan, camera.
    """
    shots = list(photos)
    if not shots:
        raise CalibrationError("no calibration photographs; take the calibration plan's shots first")
    faces = list(dict.fromkeys(s.face for s in shots))
    ref = faces[0]
    greys = [s for s in shots if s.face == ref and s.name.startswith("grey-")]
    ramp = sorted({s.level[0] for s in greys})
    bracket = sorted({s.exposure_s for s in greys})
    base = next((s.exposure_s for s in shots if s.face == ref and s.name == "red"), None)
    if len(ramp) < 3 or len(bracket) < 2 or base is None:
        raise CalibrationError(
            f"face {ref}: the photographs are not a calibration plan's (need a grey ramp of 3 steps or more "
            "through a bracket of 2 exposures or more, and the primaries); take the plan's shots"
        )
    images = [np.concatenate([_need(photos, ref, grey_name(v), t) for v in ramp], axis=1) for t in bracket]
    masks = dict(masks or {})
    # Blocks from pixels that see one level: one on an edge (the face's, the room's) averages two exposures.
    white = _need(photos, ref, grey_name(ramp[-1]), base).astype(np.float32)
    even = even_pixels(white, np.ones(white.shape[:2], bool))
    raw = recover_response(images, bracket, seen=np.concatenate([even] * len(ramp), axis=1), **options)

    def face_means(face: str, response: TableResponse, names) -> dict[str, np.ndarray]:
        """Each named shot of a face at the base exposure, linearised and averaged over the face."""
        light = {name: linearize(_need(photos, face, name, base), response) for name in names}
        if face not in masks:
            masks[face] = face_mask(light[grey_name(ramp[-1])], light[grey_name(ramp[0])])
        if not np.any(masks[face]):
            raise CalibrationError(f"face {face}: no pixel sees it (its white is no brighter than its black)")
        return {name: u[masks[face]].mean(axis=0) for name, u in light.items()}

    ends = (grey_name(ramp[0]), grey_name(ramp[-1]))
    mean = face_means(ref, TableResponse(channels=raw), ends)
    gains = mean[ends[1]] - mean[ends[0]]
    if np.any(gains <= 0):
        raise CalibrationError(
            f"face {ref}: its white is not brighter than its black in every channel; check the monitor"
        )
    _check_reference(ref, photos, base, ends, masks[ref], raw, mean)
    tables = tuple(scaled(t, 1.0 / g) for t, g in zip(raw, gains))
    mean = face_means(ref, TableResponse(channels=tables), (ends[0], *PRIMARIES))
    crosstalk = np.stack([mean[p] - mean[ends[0]] for p in PRIMARIES], axis=1)
    try:
        response = TableResponse(channels=tables, unmix=tuple(map(tuple, np.linalg.inv(crosstalk).tolist())))
    except (np.linalg.LinAlgError, ValueError):
        raise CalibrationError(f"face {ref}: the primaries' photographs cannot be un-mixed; check them") from None
    monitors = []
    for face in faces:
        stripes = [f"stripe-{i}" for i in (0, 1)]
        mean = face_means(face, response, [grey_name(v) for v in ramp] + list(PRIMARIES) + stripes)
        ramp_light = [float(mean[grey_name(v)].mean()) for v in ramp]
        gamma, black, _ = fit_monitor(np.array(ramp), np.array(ramp_light))
        if not (GAMMA_RANGE[0] < gamma < GAMMA_RANGE[1] and black >= BLACK_FLOOR):
            raise CalibrationError(
                f"face {face}: its grey ramp fits no monitor response (gamma {gamma:.2f}, black {100 * black:+.1f}% "
                f"of white; light {', '.join(f'{v:.3g}' for v in ramp_light)}): check that the face was shown and "
                "unclipped at the base exposure"
            )
        primaries = np.stack([mean[p] - mean[ends[0]] for p in PRIMARIES], axis=1) / (1.0 - black)
        monitors.append(
            MonitorCalibration(
                face=face,
                gamma=gamma,
                black=black,
                levels=ramp,
                light=ramp_light,
                white=tuple(mean[ends[1]].tolist()),
                primaries=tuple(map(tuple, primaries.tolist())),
                stripe_levels=tuple(next(s.level for s in shots if s.face == face and s.name == n) for n in stripes),
                stripes=tuple(tuple(mean[n].tolist()) for n in stripes),
            )
        )
    clipped = clipped_fractions(photos, np.array([t.clip for t in tables]))
    try:
        return PhotometricCalibration(
            created=created or datetime.now(timezone.utc),
            profile_hash=profile_hash,
            exposure_s=base,
            channels=tables,
            crosstalk=tuple(map(tuple, crosstalk.tolist())),
            monitors=monitors,
            clipped=clipped,
        )
    except ValueError as exc:  # pydantic's ValidationError is one
        raise CalibrationError(f"the calibration does not validate: {exc}; check the photographs") from None


def linearize_with(image: np.ndarray, calibration: PhotometricCalibration) -> np.ndarray:
    """Stored camera values -> un-mixed linear light, with a calibration.

    Inverts each channel's response (its black level maps to 0), then
    un-mixes the cross-talk, so a pixel seeing the reference monitor's primary
    ``p`` has light in channel ``p`` only.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8 or uint16

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Light in the reference face's primaries; 1 = its white minus black,
        averaged over the face, at ``calibration.exposure_s``.
    """
    return linearize(image, calibration.response())
