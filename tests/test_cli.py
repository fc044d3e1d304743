"""The ``facecap`` command imports only the verb it runs (each verb module pulls in numpy,
OpenCV, scipy or rclpy at its top); ``--help`` and a mistyped verb still see every verb."""
from __future__ import annotations

import subprocess
import sys

from conftest import REPO

SESSION = REPO / "bags" / "sample.session.yaml"


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)


def test_a_verb_imports_only_its_own_module():
    p = _run("import sys; from facecap_bringup.cli import main, VERB_MODULES\n"
             f"rc = main(['check-session', {str(SESSION)!r}])\n"
             "print(rc, sorted(m.rsplit('.', 1)[1] for m in sys.modules\n"
             "                 if m.startswith('facecap_bringup.verbs.')))")
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines()[-1] == "0 ['check_session']"


def test_help_and_a_typo_list_every_verb():
    from facecap_bringup.cli import VERB_MODULES

    p = subprocess.run([sys.executable, "-m", "facecap_bringup.cli", "proces"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert all(f"'{v.replace('_', '-')}'" in p.stderr for v in VERB_MODULES), p.stderr
