"""The C shield core proves its build on the golden vectors: a C99 program (no Python) linking
shields/core/corridor_shield.c answers every committed case as the specification (tests.oracle) does for
the linear-braking safe set, and as the core recorded it for the braking-path safe set."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.core.make_golden import GOLDEN_PATH, main

ROOT = Path(__file__).resolve().parents[2]
CORE = ROOT / "shields" / "core"
PROGRAM_SOURCE = Path(__file__).with_name("golden_test.c")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
SUMMARY = re.compile(r"^golden: (\d+) cases, (\d+) failures$", re.MULTILINE)

needs_core = pytest.mark.skipif(
    not (CORE / "corridor_shield.c").exists(), reason="the C core shields/core/corridor_shield.c is absent"
)


def build_core_program(source: Path, directory: Path) -> Path:
    """The C99 program ``source`` linked with the core, compiled with a C compiler (required by the
    project, no fallback) into ``directory``."""
    compiler = shutil.which("cc")
    assert compiler is not None, "no C compiler (cc) on PATH"
    program = directory / source.stem
    subprocess.run(
        [compiler, *CFLAGS, "-I", str(CORE), str(source), str(CORE / "corridor_shield.c"), "-lm"]
        + ["-o", str(program)],
        check=True,
        capture_output=True,
        text=True,
    )
    return program


@pytest.fixture(scope="module")
def golden_program(tmp_path_factory) -> Path:
    """golden_test.c and the core, compiled."""
    return build_core_program(PROGRAM_SOURCE, tmp_path_factory.mktemp("golden"))


def run_program(program: Path, golden: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(program), str(golden)], capture_output=True, text=True, timeout=120)


def cases_in(text: str) -> list[str]:
    return re.findall(r"^case (\S+) ", text, re.MULTILINE)


@needs_core
def test_the_core_answers_every_golden_case(golden_program):
    result = run_program(golden_program, GOLDEN_PATH)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = SUMMARY.search(result.stdout)
    assert summary is not None, result.stdout
    assert int(summary.group(1)) == len(cases_in(GOLDEN_PATH.read_text())) >= 290
    assert int(summary.group(2)) == 0


BRAKING_PATH_OUTCOMES = ("nominal", "blended", "braking", "braking_unsafe", "recovering", "recovery")


def braking_path_outcomes(text: str) -> list[str]:
    """The expected outcome of every braking-path case (those with a ``path`` line)."""
    return re.findall(r"^expect (\S+) .*\npath ", text, re.MULTILINE)


def test_the_braking_path_cases_cover_every_outcome_with_a_small_file():
    text = GOLDEN_PATH.read_text()
    outcomes = braking_path_outcomes(text)
    assert len(outcomes) >= 140
    for outcome in BRAKING_PATH_OUTCOMES:
        assert outcomes.count(outcome) >= 6, outcome
    assert len(re.findall(r"^case bp-traffic-", text, re.MULTILINE)) >= 40
    assert len(text.encode()) < 700_000


@needs_core
@pytest.mark.parametrize("field, what", [(1, "flown[0]"), (4, "blend"), (8, "cs_backup[0]")])
def test_a_braking_path_answer_moved_fails_naming_its_case(golden_program, tmp_path, field, what):
    """One flown step, blend or backup number of one blended case moved by 1e-6: the program exits non-zero
    and names that case and that answer."""
    lines = GOLDEN_PATH.read_text().split("\n")
    i = next(
        i
        for i, line in enumerate(lines)
        if line.startswith("expect blended ") and lines[i + 1][:5] == "path "
    )
    case_name = next(line.split()[1] for line in reversed(lines[:i]) if line.startswith("case "))
    fields = lines[i + 1].split()
    fields[field] = repr(float(fields[field]) + 1e-6)
    lines[i + 1] = " ".join(fields)
    moved = tmp_path / "golden_moved.txt"
    moved.write_text("\n".join(lines))
    result = run_program(golden_program, moved)
    assert result.returncode == 1
    assert re.search(
        rf"^FAIL case {re.escape(case_name)}: {re.escape(what)} ", result.stdout, re.MULTILINE
    ), result.stdout
    assert SUMMARY.search(result.stdout).group(2) == "1"


@needs_core
def test_a_row_moved_by_a_micrometre_per_second_squared_fails_naming_its_case(golden_program, tmp_path):
    """One h of one row moved by 1e-6 m/s^2: the program exits non-zero and names that case and row."""
    lines = GOLDEN_PATH.read_text().split("\n")
    case_name, row_line = None, None
    for i, line in enumerate(lines):
        if line.startswith("case "):
            case_name = line.split()[1]
        elif line.startswith("expect ") and not lines[i + 1].startswith("case "):
            row_line = i + 1  # the first listed row
            break
    fields = lines[row_line].split()
    fields[3] = repr(float(fields[3]) + 1e-6)
    lines[row_line] = " ".join(fields)
    moved = tmp_path / "golden_moved.txt"
    moved.write_text("\n".join(lines))
    result = run_program(golden_program, moved)
    assert result.returncode == 1
    failure = rf"^FAIL case {re.escape(case_name)} row \d+: "
    assert re.search(failure, result.stdout, re.MULTILINE), result.stdout
    assert SUMMARY.search(result.stdout).group(2) == "1"


def test_the_committed_golden_file_is_what_the_oracle_and_the_core_generate_today(capsys):
    assert main(["--check"]) == 0, capsys.readouterr().out
