"""The virtual stage moves the virtual rig's backdrop; an injected alarm stops a move."""

from __future__ import annotations

import numpy as np
import pytest

from envmatte.errors import DeviceError

from .test_virtual_devices import SEQUENCE, TIMEOUT, Rig, _direct_rig


def test_photographs_show_the_backdrop_where_the_stage_put_it():
    rig = Rig(camera={"noise": 0.0}, faces=("back",), stage={"speed_mm_s": 5000.0, "max_mm": 400.0}).open()
    direct = _direct_rig(faces=("back",), noise=0.0)
    rig.world.object_present = True
    pattern = SEQUENCE.render("stripe-x-2")
    rig.displays["back"].show(pattern)
    near = rig.shoot()
    rig.stage.move_to(300.0, timeout=TIMEOUT)
    far = rig.shoot()
    np.testing.assert_array_equal(near, direct.photograph({"back": pattern}, with_object=True))
    np.testing.assert_array_equal(far, direct.at_depth(300.0).photograph({"back": pattern}, with_object=True))
    assert not np.array_equal(near, far), "the sphere's view of the backdrop changes with its depth"
    assert rig.camera.perspective_mm == direct.perspective_mm == 1750.0


def test_an_alarm_stops_the_move_part_way_and_unhomes_the_stage():
    rig = Rig(faces=("back",), stage={"speed_mm_s": 2000.0, "faults": {"alarm_on": [2]}}).open()
    stage = rig.stage
    stage.home(timeout=TIMEOUT)  # move 0
    stage.move_to(40.0, timeout=TIMEOUT)  # move 1
    with pytest.raises(DeviceError, match="ALARM.*home it, then resume"):
        stage.move_to(100.0, timeout=TIMEOUT)  # move 2
    assert stage.position() == pytest.approx(70.0) and rig.world.stage_mm == pytest.approx(70.0)
    assert not stage.homed
    stage.move_to(100.0, timeout=TIMEOUT)
    assert stage.position() == 100.0 and rig.world.stage_mm == 100.0
