"""The PTP package's docstring examples run (``drivers`` is outside the doctest paths)."""

import doctest

import pytest

import drivers.ptp.codes
import drivers.ptp.parser
import drivers.ptp.props


@pytest.mark.parametrize("module", [drivers.ptp.codes, drivers.ptp.parser, drivers.ptp.props])
def test_docstring_examples(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0
