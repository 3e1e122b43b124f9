"""Shared test plumbing: the accuracy table is printed at the end of every run."""

from __future__ import annotations

import pytest

ACCURACY: dict[str, list] = {}


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if not ACCURACY:
        return
    from rigd.evaluate import accuracy_table

    terminalreporter.section("accuracy on the virtual rig (PSNR over object pixels, dB)")
    terminalreporter.write_line(accuracy_table(ACCURACY))
