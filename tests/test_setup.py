"""Set-up contract: pinned dependencies, an idempotent venv, the README's first commands."""
from __future__ import annotations

import re
import subprocess
from importlib.metadata import version

from conftest import REPO

PINS = {"ros-jazzy-rclpy": "7.1.6", "ros-jazzy-common-interfaces": "5.3.6",
        "ros-jazzy-rmw-fastrtps-cpp": "8.4.3"}


def _constraints() -> dict[str, str]:
    out = {}
    for line in (REPO / "requirements" / "constraints.txt").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)$", line.strip())
        if m:
            out[m.group(1).lower().replace("_", "-")] = m.group(2)
    return out


def test_every_direct_dependency_is_pinned_and_installed_at_its_pin():
    pins = _constraints()
    for name, v in PINS.items():
        assert pins[name] == v
    for line in (REPO / "requirements" / "requirements.txt").read_text().splitlines():
        name = line.split("#")[0].strip().lower()
        if name:
            assert name in pins, f"{name} is not pinned in constraints.txt"
            assert version(name) == pins[name], f"{name} {version(name)} != pin {pins[name]}"


def test_venv_is_up_to_date_so_a_second_make_installs_nothing():
    r = subprocess.run(["make", "-q", "venv"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, "make venv would reinstall: " + r.stdout + r.stderr


def test_readme_shows_the_two_setup_commands_first():
    text = (REPO / "README.md").read_text()
    first_code = re.search(r"```(?:\w+)?\n(.*?)```", text, re.S).group(1)
    assert "make demo" in first_code and "make test" in first_code


def test_ci_runs_make_test():
    assert "make test" in (REPO / ".ci" / "run").read_text()


def test_readme_embeds_the_session_example_verbatim():
    example = (REPO / "docs" / "session.example.yaml").read_text().rstrip()
    assert example in (REPO / "README.md").read_text(), \
        "README's session example differs from docs/session.example.yaml"
