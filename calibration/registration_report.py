"""A registration as a technician reads it: the camera's view with the decoded grid, and the error map.

Left, the backdrop's white reference photograph with the texture grid the
registration found drawn over it (a line every ``grid`` texels, yellow), and
its outliers in red; right, a heat map of how far each pixel's own decode lies from the fitted
model (``Registration.error``: black 0 to white at ``scale`` texels; grey
where the camera does not see the backdrop; single decodes scatter by a
fraction of a texel, the dense map averages them), with the median and 99th
percentile written in. A lens the model does not fit, a monitor that moved during the
reference pass or a badly focused camera show as structure in the heat map.
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.registration import Registration

FONT = cv2.FONT_HERSHEY_SIMPLEX


def registration_image(white: np.ndarray, registration: Registration, *, grid: int = 16, scale: float = 0.75) -> np.ndarray:
    """The report picture.

    Parameters
    ----------
    white : (H, W, 3) float
        The backdrop's linear reference photograph of ``solid-0``.
    registration : Registration
    grid : int
        Texels between grid lines.
    scale : float
        Error, in texels, drawn white.

    Returns
    -------
    (H + 20, 2 W, 3) uint8
        RGB, the view on the left and the error map on the right, a caption below.
    """
    h, w = registration.shape
    view = np.clip(np.asarray(white, np.float64) / max(float(np.quantile(white, 0.99)), 1e-6), 0, 1) ** (1 / 2.2)
    view = (view * 255).astype(np.uint8)
    u, v = (np.nan_to_num(c, nan=-1.0) // grid for c in (registration.u, registration.v))
    line = np.zeros((h, w), bool)
    for cell in (u, v):
        line[:, 1:] |= cell[:, 1:] != cell[:, :-1]
        line[1:, :] |= cell[1:, :] != cell[:-1, :]
    line &= registration.valid
    view[line] = (255, 220, 0)
    view[registration.outliers] = (255, 0, 0)
    error = np.nan_to_num(registration.error, nan=0.0)
    heat = (np.clip(error / scale, 0, 1) * 255).astype(np.uint8)
    heat = np.repeat(heat[..., None], 3, axis=-1)
    heat[~registration.valid] = (96, 96, 96)
    seen = registration.error[registration.valid & np.isfinite(registration.error)]
    caption = np.full((20, 2 * w, 3), 255, np.uint8)
    if seen.size:
        text = (
            f"decodes against the fitted model: median {np.median(seen):.3f}, p99 {np.quantile(seen, 0.99):.3f} texel; "
            f"outliers {registration.outlier_count}"
        )
    else:
        text = "no pixel registered"
    cv2.putText(caption, text, (4, 14), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([np.concatenate([view, heat], axis=1), caption], axis=0)
