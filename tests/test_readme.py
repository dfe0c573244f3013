"""The README's ten-line example runs as printed and flies a bounded, shielded command."""

import contextlib
import io
import re
from pathlib import Path

import numpy as np

from corridor_safe.shields import STATUSES

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_ten_line_example_runs_and_flies_a_shielded_command_inside_the_acceleration_ball():
    section = README.read_text().split("## In ten lines", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert len(code.strip().splitlines()) <= 10
    namespace: dict = {}
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        exec(compile(code, str(README), "exec"), namespace)
    action = namespace["action"]
    assert action.status in STATUSES
    assert np.all(np.isfinite(action.accel)) and np.linalg.norm(action.accel) <= 0.3 + 1e-9
    assert action.status in printed.getvalue()
