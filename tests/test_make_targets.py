"""The README's commands go through the Makefile: every script a target runs must be in the repository."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_every_script_a_make_target_runs_exists():
    makefile = (REPO / "Makefile").read_text()
    scripts = re.findall(r"bash (scripts/[\w.-]+\.sh)", makefile)
    assert {"scripts/demo.sh", "scripts/run_tests.sh", "scripts/setup.sh"} <= set(scripts)
    missing = [s for s in scripts if not (REPO / s).is_file()]
    assert not missing, f"Makefile runs scripts that are not in the repository: {missing}"


def test_readme_names_the_two_make_targets():
    readme = (REPO / "README.md").read_text()
    makefile = (REPO / "Makefile").read_text()
    for target in ("demo", "test"):
        assert f"make {target}" in readme
        assert re.search(rf"^{target}:", makefile, re.MULTILINE), target
