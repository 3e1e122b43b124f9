import json

import numpy as np
import pytest

from envmatte.errors import PatternError
from extraction.patterns import GREEN, MAGENTA, PatternSequence, full_levels, gray_code


def test_512_texels_need_nine_levels_per_axis():
    seq = PatternSequence(512)
    assert seq.levels == 9
    assert len(seq) == 2 + 18
    assert [p.name for p in seq.stripes("x")][0] == "stripe-x-8"


@pytest.mark.parametrize("n", [2, 5, 64, 100, 512])
def test_every_texel_has_its_own_code_and_neighbours_differ_in_one_bit(n):
    seq = PatternSequence(n)
    bits = np.stack([(seq.profile(p)[:, 1] > 0.5) for p in seq.stripes("x")], axis=1)
    codes = bits @ (1 << np.arange(bits.shape[1]))
    assert len(set(codes.tolist())) == n
    assert np.all(np.sum(bits[1:] != bits[:-1], axis=1) == 1)


def test_stripes_are_magenta_and_green_and_vary_along_their_axis():
    seq = PatternSequence(16)
    x = seq.render("stripe-x-0")
    y = seq.render("stripe-y-0")
    assert x.shape == (16, 16, 3) and x.dtype == np.float32
    assert np.all(x == x[:1])  # vertical stripes: same in every row
    assert np.all(y == y[:, :1])
    colors = {tuple(c) for c in x.reshape(-1, 3).tolist()}
    assert colors == {MAGENTA, GREEN}
    assert np.all(seq.render("solid-0") == 1.0) and np.all(seq.render("solid-1") == 0.0)


def test_fewer_levels_keep_the_coarsest_bits():
    seq = PatternSequence(64, levels=3)
    assert [p.bit for p in seq.stripes("y")] == [5, 4, 3]
    first = seq.profile(seq.pattern("stripe-x-5"))[:, 1]
    assert np.all(first[:32] == 0) and np.all(first[32:] == 1)


def test_json_round_trip():
    seq = PatternSequence(128, levels=5)
    again = PatternSequence.from_json(seq.to_json())
    assert again == seq
    assert json.loads(seq.to_json())["patterns"][2]["name"] == "stripe-x-6"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"resolution": 1}, "resolution"),
        ({"resolution": 64, "levels": 7}, "levels"),
        ({"resolution": 64, "solid_colors": ((1, 1, 1), (1, 1, 0.9))}, "solid_colors"),
        ({"resolution": 64, "stripe_colors": ((2, 0, 0), (0, 1, 0))}, "stripe_colors"),
    ],
)
def test_bad_sequences_name_the_field(kwargs, message):
    with pytest.raises(PatternError, match=message):
        PatternSequence(**kwargs)


def test_unknown_pattern_and_mismatched_listing_are_refused():
    seq = PatternSequence(32)
    with pytest.raises(PatternError, match="stripe-x-9"):
        seq.pattern("stripe-x-9")
    data = seq.to_dict()
    data["patterns"] = data["patterns"][:-1]
    with pytest.raises(PatternError, match="do not match"):
        PatternSequence.from_dict(data)


def test_gray_code_and_levels():
    assert gray_code(np.arange(8)).tolist() == [0, 1, 3, 2, 6, 7, 5, 4]
    assert full_levels(512) == 9 and full_levels(513) == 10 and full_levels(2) == 1
