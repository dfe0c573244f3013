"""The C shield core's public entry points on inputs outside their contract: a C99 program (no Python,
tests/core/inputs_test.c) checks settings bounds, NULL pointers, corridor indices out of range, NaN and
infinity (refused, or failing closed), NaN propagation in cs_violation, sizes that overflow, and the
braking-path safe set's settings, cs_path_safe and cs_backup."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from tests.core.test_golden import build_core_program, needs_core

PROGRAM_SOURCE = Path(__file__).with_name("inputs_test.c")
SUMMARY = re.compile(r"^inputs: (\d+) checks, (\d+) failures$", re.MULTILINE)


@needs_core
def test_every_entry_point_refuses_or_fails_closed_on_inputs_outside_its_contract(tmp_path):
    program = build_core_program(PROGRAM_SOURCE, tmp_path)
    result = subprocess.run([str(program)], capture_output=True, text=True, timeout=120)
    summary = SUMMARY.search(result.stdout)
    assert summary is not None, result.stdout + result.stderr
    assert result.returncode == 0 and summary.group(2) == "0", result.stdout
    assert int(summary.group(1)) >= 110
