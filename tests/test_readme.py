"""The README's first screen and CI must not drift apart."""

from __future__ import annotations

import re

from sitl_helpers import ROOT


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    first_block = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    return [ln for ln in first_block.splitlines() if ln.strip() and not ln.startswith("#")]


def test_readme_first_screen_has_the_install_and_fly_and_the_test_command():
    install_and_fly, test = _readme_commands()
    assert "pip install ." in install_and_fly and install_and_fly.endswith("arc-sitl run")
    assert "pytest" in test
    head = (ROOT / "README.md").read_text().splitlines()[:25]
    assert any("arc-sitl run" in ln for ln in head) and any("pytest" in ln for ln in head)


def test_ci_runs_the_readme_commands_verbatim():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for cmd in _readme_commands():
        assert cmd in ci
