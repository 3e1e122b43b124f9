"""Driver settings from a rig profile: validated by each driver's pydantic model, errors a technician can act on."""

from __future__ import annotations

from typing import Any, Mapping, TypeVar

from pydantic import BaseModel, ValidationError

from envmatte.errors import DeviceError

Model = TypeVar("Model", bound=BaseModel)


def parse_settings(model: type[Model], name: str, what: str, settings: Mapping[str, Any]) -> Model:
    """``model`` validated from ``settings``, or one DeviceError naming every bad key and the known ones.

    Parameters
    ----------
    model : pydantic model class
        The driver's settings (unknown keys forbidden).
    name : str
        The device, as messages name it (``"camera"``, ``"back monitor"``).
    what : str
        What the settings are for, e.g. ``"GRBL stage"``.
    """
    try:
        return model.model_validate(dict(settings))
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in exc.errors())
        raise DeviceError(
            name,
            f"bad settings for the {what}: {problems} (known settings: {', '.join(model.model_fields)}); "
            "correct them in the rig profile",
        ) from exc
