"""Photometric linearisation: stored camera values -> linear radiance.

The extraction equations are linear in light, so photographs must be turned
back into linear units before use. A session's manifest names the camera's
response; this module inverts it.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class LinearResponse(BaseModel):
    """Stored value proportional to radiance: ``linear = value / white``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["linear"] = "linear"
    white: float = Field(65535.0, gt=0)


class GammaResponse(BaseModel):
    """Power-law response: ``value = white * linear ** (1 / gamma)``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["gamma"] = "gamma"
    gamma: float = Field(gt=0)
    white: float = Field(65535.0, gt=0)


Response = Annotated[Union[LinearResponse, GammaResponse], Field(discriminator="kind")]


def linearize(image: np.ndarray, response: LinearResponse | GammaResponse) -> np.ndarray:
    """Invert the camera response.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), integer or float
        Stored camera values.
    response : LinearResponse or GammaResponse

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Linear radiance, 1.0 at the response's white point.

    Examples
    --------
    >>> linearize(np.array([[[0, 16384, 65535]]]), GammaResponse(gamma=2.0)).round(4).tolist()
    [[[0.0, 0.0625, 1.0]]]
    """
    x = np.asarray(image, dtype=np.float32) / np.float32(response.white)
    if isinstance(response, GammaResponse):
        x = np.power(np.clip(x, 0.0, None), np.float32(response.gamma))
    return x
