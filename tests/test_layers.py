"""The floors are enforced: import-linter's contracts in pyproject.toml (imports point down only, cli >
export > train > runtime > shields > core, and no floor imports the package root) hold on the installed
layout, and an upward import planted in a copy of it breaks them."""

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("importlinter")

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = REPO / "pyproject.toml"


def installed_layout(root: Path) -> Path:
    """The package's Python files laid out as an install puts them (``shields/`` as
    ``corridor_safe/shields`` and so on, from pyproject's package list and package-dir)."""
    setuptools = tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"]
    folders = setuptools.get("package-dir", {})
    for package in setuptools["packages"]:
        source = REPO / folders.get(package, package.replace(".", "/"))
        target = root / package.replace(".", "/")
        target.mkdir(parents=True, exist_ok=True)
        for module in source.glob("*.py"):
            shutil.copy(module, target / module.name)
    return root


def lint_imports(layout: Path) -> subprocess.CompletedProcess:
    command = shutil.which("lint-imports", path=Path(sys.executable).parent) or shutil.which("lint-imports")
    if command is None:
        pytest.skip("lint-imports is not installed")
    return subprocess.run(
        [command, "--no-cache", str(PYPROJECT)],
        cwd=layout,
        env=dict(os.environ, PYTHONPATH=str(layout)),
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_floors_and_the_package_root_contracts_are_kept(tmp_path):
    result = lint_imports(installed_layout(tmp_path))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "2 kept, 0 broken" in result.stdout


@pytest.mark.parametrize(
    "module,planted,broken",
    [
        ("core/geometry.py", "from corridor_safe.runtime import policy", "core is not allowed to import"),
        ("shields/qp.py", "import corridor_safe", "shields is not allowed to import corridor_safe:"),
    ],
)
def test_an_upward_import_breaks_a_contract(tmp_path, module, planted, broken):
    layout = installed_layout(tmp_path)
    with open(layout / "corridor_safe" / module, "a") as f:
        f.write(f"\n{planted}  # planted upward import\n")
    result = lint_imports(layout)
    assert result.returncode != 0
    assert broken in result.stdout, result.stdout
