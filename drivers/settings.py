"""Driver settings from a rig profile: validated by each driver's pydantic model, errors a technician can act on.

Every driver declares its settings as one pydantic model (unknown keys
forbidden) and publishes it on its entry point's factory with
:func:`publishes`, so a profile is checked against it without building a
device (:func:`drivers.registry.settings_model`, ``rigctl profile check``);
the factory validates with the same model through :func:`parse_settings`.

A model may also tell the profile check about the rig, through optional
members of its validated settings:

``soft_limits``
    a stage's ``(min_mm, max_mm)`` travel, or None when not given; every
    ``depths_mm`` of the profile must lie within it.
``texels``
    a camera that photographs a virtual rig: the monitors' texels per side,
    which must equal the profile's ``patterns.resolution``.
"""

from __future__ import annotations

import difflib
from typing import Any, Callable, Mapping, TypeVar

from pydantic import BaseModel, ValidationError

from envmatte.errors import DeviceError

Model = TypeVar("Model", bound=BaseModel)
Factory = TypeVar("Factory", bound=Callable[..., Any])


def publishes(model: type[BaseModel]) -> Callable[[Factory], Factory]:
    """Decorate a driver factory: its settings are ``model`` (read back as ``factory.settings_model``).

    >>> from pydantic import BaseModel, ConfigDict
    >>> class Lamp(BaseModel):
    ...     model_config = ConfigDict(extra="forbid")
    ...     watts: float = 60
    >>> @publishes(Lamp)
    ... def create_lamp(name, settings, context=None):
    ...     return parse_settings(Lamp, name, "lamp", settings)
    >>> create_lamp.settings_model is Lamp
    True
    """

    def mark(factory: Factory) -> Factory:
        factory.settings_model = model  # type: ignore[attr-defined]
        return factory

    return mark


def unknown_key(key: str, known: list[str], *, what: str = "setting", named: bool = False, listed: bool = True) -> str:
    """The words for a key no model field has, with the nearest known one.

    ``named`` puts the key in the words (otherwise its location says which);
    ``listed`` names the known keys when none is near.

    >>> unknown_key("isso", ["iso", "shutter"])
    "unknown setting, did you mean 'iso'?"
    >>> unknown_key("colour", ["iso", "shutter"], named=True)
    "unknown setting 'colour'; known: iso, shutter"
    """
    head = f"unknown {what} {key!r}" if named else f"unknown {what}"
    close = difflib.get_close_matches(key.rsplit(".", 1)[-1], known, n=1)
    if close:
        return f"{head}, did you mean {close[0]!r}?"
    return f"{head}; known: {', '.join(known)}" if listed else head


def describe_error(error: Mapping[str, Any], model: type[BaseModel], *, named: bool = False, listed: bool = True) -> str:
    """One pydantic error of ``model`` in the technician's words, without its location.

    ``named`` and ``listed`` are :func:`unknown_key`'s, for an unknown key.
    """
    loc = tuple(error["loc"])
    if error["type"] == "extra_forbidden":
        known = list(_fields_at(model, loc[:-1]))
        return unknown_key(".".join(map(str, loc)), known, named=named, listed=listed)
    return str(error["msg"]).removeprefix("Value error, ")


def _fields_at(model: type[BaseModel], loc: tuple) -> dict[str, Any]:
    """The fields of the sub-model at ``loc`` within ``model`` (empty where it is no model)."""
    tp: Any = model
    for part in loc:
        fields = getattr(tp, "model_fields", None)
        if not isinstance(part, str) or fields is None or part not in fields:
            return {}
        tp = fields[part].annotation
        for arg in getattr(tp, "__args__", ()):  # Optional[Sub] -> Sub
            if isinstance(arg, type) and issubclass(arg, BaseModel):
                tp = arg
    return dict(getattr(tp, "model_fields", {}))


def parse_settings(
    model: type[Model],
    name: str,
    what: str,
    settings: Mapping[str, Any],
    *,
    error: type[DeviceError] = DeviceError,
) -> Model:
    """``model`` validated from ``settings``, or one error naming every bad key and the known ones.

    Parameters
    ----------
    model : pydantic model class
        The driver's settings (unknown keys forbidden).
    name : str
        The device, as messages name it (``"camera"``, ``"back monitor"``).
    what : str
        What the settings are for, e.g. ``"GRBL stage"``.
    error : DeviceError subclass, optional
        The driver's own error for bad settings.

    >>> from pydantic import BaseModel, ConfigDict
    >>> class Lamp(BaseModel):
    ...     model_config = ConfigDict(extra="forbid")
    ...     watts: float = 60
    >>> parse_settings(Lamp, "lamp", "lamp", {"wats": 40})
    Traceback (most recent call last):
    ...
    envmatte.errors.DeviceError: lamp: bad settings for the lamp: unknown setting 'wats', did you mean 'watts'? (known settings: watts); correct them in the rig profile
    """
    try:
        return model.model_validate(dict(settings))
    except ValidationError as exc:
        problems = "; ".join(_located(e, model) for e in exc.errors())
        raise error(
            name,
            f"bad settings for the {what}: {problems} (known settings: {', '.join(model.model_fields)}); "
            "correct them in the rig profile",
        ) from exc


def _located(error: Mapping[str, Any], model: type[BaseModel]) -> str:
    loc = tuple(error["loc"])
    if error["type"] == "extra_forbidden":  # the message's tail lists the known settings
        return describe_error(error, model, named=True, listed=len(loc) > 1)
    words = describe_error(error, model)
    if not loc:
        return words
    given = error.get("input")
    shown = f" = {given!r}" if isinstance(given, (str, int, float, bool)) else ""
    return f"{'.'.join(map(str, loc))}{shown}: {words}"
