"""The virtual driver's part of ``rigctl doctor``: its devices are simulated, so there is nothing to look for.

Registered as ``CHECK`` in the entry-point group ``envmatte.doctor``.
"""

from __future__ import annotations

from typing import Any, Sequence

from drivers.protocols import OK, DoctorCheck, Probed, Verdict
from drivers.registry import KINDS

SIMULATED = Verdict(OK, "ok (virtual): simulated by drivers/virtual, nothing to plug in")


def check_devices(specs: Sequence[Any], _: Probed) -> list[list[Verdict]]:
    return [[SIMULATED] for _spec in specs]


CHECK = DoctorCheck(
    devices=tuple((kind, "virtual") for kind in KINDS),
    check=check_devices,
)
