"""``rigctl completion``: shell scripts generated from the parser, so they name every command."""

from __future__ import annotations

import argparse
import shutil
import subprocess

import pytest

from rigd.cli import build_parser, main


def commands() -> list[str]:
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return list(sub.choices)


def script(shell: str, capsys) -> str:
    assert main(["completion", shell]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("shell", ["bash", "zsh"])
def test_the_script_names_every_command(shell, capsys):
    text = script(shell, capsys)
    assert "rigctl" in text
    for command in commands():
        assert command in text, command
    assert {"composite", "export", "completion", "start-session", "view"} <= set(commands())


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_bash_completes_commands_options_and_choices(tmp_path, capsys):
    (tmp_path / "rigctl.bash").write_text(script("bash", capsys))

    def complete(*words: str) -> list[str]:
        line = " ".join(("rigctl", *words))
        program = (
            f"source {tmp_path / 'rigctl.bash'}; COMP_WORDS=(rigctl {' '.join(repr(w) for w in words)}); "
            f"COMP_CWORD={len(words)}; COMP_LINE={line!r}; COMP_POINT={len(line)}; _shtab_rigctl; "
            'printf "%s\\n" "${COMPREPLY[@]}"'
        )
        done = subprocess.run(["bash", "-c", program], capture_output=True, text=True, cwd=tmp_path, timeout=30)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()

    assert sorted(complete("comp")) == ["completion", "composite"]
    assert "--half" in complete("export", "--h")
    assert complete("composite", "--bit-depth", "") == ["8", "16", "32"]
    (tmp_path / "m.npz").write_bytes(b"")
    assert "m.npz" in complete("composite", "m")  # a matte is a path


def test_an_unknown_shell_is_a_usage_error_with_a_hint(capsys):
    with pytest.raises(SystemExit) as info:
        main(["completion", "bsh"])
    assert info.value.code == 2 and "did you mean bash" in capsys.readouterr().err
