"""USB framing through pyusb and the emulated bus: packet boundaries, zero-length packets, the unknown length."""

from __future__ import annotations

import io
import os

import pytest

from drivers.ptp.codes import Op, Prop, Response
from drivers.ptp.parser import pack_value

MPS = 512
SIZES = [0, 1, MPS - 12, MPS - 11, 2 * MPS - 12, 3 * MPS, 64 * MPS - 12, (1 << 20) - 12, (1 << 20) + 5, 3 * (1 << 20) - 12]


def _roundtrip(cam, emu, size):
    data = os.urandom(size)
    handle = emu.add_object(data, filename=f"S{size}.JPG")
    buf = io.BytesIO()
    assert cam.download_to(handle, buf, timeout=5) == size
    assert buf.getvalue() == data
    cam.session.call(Op.GetStorageIDs, want_data=True)  # the pipe is in step afterwards


@pytest.mark.parametrize("send_zlp", [True, False], ids=["zlp", "no-zlp"])
@pytest.mark.parametrize("size", SIZES)
def test_objects_of_every_framing_download_byte_exact(make, size, send_zlp):
    cam, emu = make(send_zlp=send_zlp)
    cam.open()
    _roundtrip(cam, emu, size)


@pytest.mark.parametrize("size", [MPS - 12, 5000, 4 * MPS - 12, (1 << 20) + 100])
def test_the_unknown_length_streams_to_the_short_packet(make, size):
    cam, emu = make(unknown_length_from=0)
    cam.open()
    _roundtrip(cam, emu, size)


def test_small_reads_many_times_over(make):
    cam, emu = make()
    cam.transport.chunk = 4 * MPS
    cam.open()
    assert cam.transport.chunk == 4 * MPS
    _roundtrip(cam, emu, 100_000)


def test_a_data_out_phase_filling_its_packet_ends_with_a_zero_length_packet(opened):
    cam, emu = opened
    # 12 + 500 = 512 bytes: the host must send a zero-length packet after it, and the camera must see it
    payload = pack_value(0x0004, 200) + b"\x00" * (MPS - 12 - 2)
    reply = cam._run(
        lambda: cam.session.call(Op.SetDevicePropValue, (Prop.ExposureIndex,), data_out=payload, check=False), 2, "set"
    )
    assert reply.code == Response.OK and emu.props[Prop.ExposureIndex].current == 200
    assert emu._zlp_expected is False
    cam.trigger(timeout=2)
