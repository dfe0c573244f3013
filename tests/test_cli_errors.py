"""Every ordinary mistake on the command line is one line on stderr naming the argument or config field,
exit status 2, and nothing written or flown first."""

import argparse
import io
import sys
import zipfile
from pathlib import Path

import pytest

import corridor_safe.cli
from corridor_safe.cli import build_parser, main
from corridor_safe.runtime.shipped import shipped_models
from corridor_safe.train.config import CONFIG_DIR

FP32_ONNX = shipped_models()["fp32"][0]

# (command line, the exact first line of stderr; a trailing "..." means "starts with").
CASES = {
    "quantize-missing-model": (
        "quantize --model missing.onnx --out out.onnx",
        "corridor-safe quantize: error: argument --model: missing.onnx: does not exist",
    ),
    "quantize-truncated-model": (
        "quantize --model truncated.onnx --out out.onnx",
        "corridor-safe quantize: error: argument --model: truncated.onnx: is not a loadable ONNX model ...",
    ),
    "bench-act-truncated-model": (
        "bench act --model truncated.onnx --calls 10",
        "corridor-safe bench: error: argument --model: truncated.onnx: is not a loadable ONNX model ...",
    ),
    "export-config-as-checkpoint": (
        "export --checkpoint smoke.toml --out out.onnx",
        "corridor-safe export: error: argument --checkpoint: smoke.toml: not a checkpoint written by "
        "corridor-safe train",
    ),
    "export-truncated-checkpoint": (
        "export --checkpoint truncated.pt --out out.onnx",
        "corridor-safe export: error: argument --checkpoint: truncated.pt: not a checkpoint written by "
        "corridor-safe train (...",
    ),
    "config-d_model-word": (
        "train --config d_model.toml --out run",
        "corridor-safe train: error: training config d_model.toml: d_model must be an integer, got 'sixteen'",
    ),
    "bench-act-calls-0": (
        "bench act --calls 0",
        "corridor-safe bench: error: argument --calls: must be an integer >= 1, got '0'",
    ),
    "bench-shield-samples-0": (
        "bench shield --samples 0",
        "corridor-safe bench: error: argument --samples: must be an integer >= 1, got '0'",
    ),
    "bench-sim-steps-0": (
        "bench sim --steps 0",
        "corridor-safe bench: error: argument --steps: must be an integer >= 1, got '0'",
    ),
    "render-without-matplotlib": (
        "render --out flight.png",
        "corridor-safe render: error: render needs matplotlib, which is not installed: "
        "pip install 'corridor-safe[plot]'",
    ),
    "report-without-matplotlib": (
        "report --run run",
        "corridor-safe report: error: report needs matplotlib, which is not installed: "
        "pip install 'corridor-safe[plot]'",
    ),
    "train-without-torch": (
        "train --config smoke --out run",
        "corridor-safe train: error: train needs torch, which is not installed: "
        "pip install 'corridor-safe[train]'",
    ),
    "export-parity-observations-0": (
        "export --checkpoint run --out out.onnx --parity-observations 0",
        "corridor-safe export: error: argument --parity-observations: must be an integer >= 1, got '0'",
    ),
    "config-actor_lr-negative": (
        "train --config actor_lr.toml --out run",
        "corridor-safe train: error: training config actor_lr.toml: actor_lr must be > 0, got -1",
    ),
    "config-gamma-3": (
        "train --config gamma.toml --out run",
        "corridor-safe train: error: training config gamma.toml: gamma must be in (0, 1], got 3",
    ),
    "config-unknown-key": (
        "train --config typo.toml --out run",
        "corridor-safe train: error: training config typo.toml: unknown key 'actor_rl' (did you mean "
        "'actor_lr'?)",
    ),
    "config-unknown-name": (
        "train --config defualt",
        "corridor-safe train: error: training config 'defualt' does not exist: it is neither a file nor a "
        "shipped config ...",
    ),
    "static-ncfos-negative": (
        "evaluate --static-ncfos -2",
        "corridor-safe evaluate: error: argument --static-ncfos: must be an integer >= 0, got '-2'",
    ),
    "path-with-a-bad-route": (
        "evaluate --path cttcttc,cttxc",
        "corridor-safe evaluate: error: argument --path: pattern must be a non-empty string of 'c' and 't', "
        "got 'cttxc'",
    ),
    "seed-negative": (
        "evaluate --seed -1",
        "corridor-safe evaluate: error: argument --seed: must be an integer >= 0, got '-1'",
    ),
    "uavs-beyond-release-spots": (
        "evaluate --uavs 12,40",
        "corridor-safe evaluate: error: argument --uavs: UAV counts must lie in 1..37 (release spots), "
        "got '40'",
    ),
    "render-zeta-0": (
        "render --zeta 0",
        "corridor-safe render: error: argument --zeta: must be a number in (0, 1], got '0'",
    ),
    "episodes-0": (
        "evaluate --episodes 0",
        "corridor-safe evaluate: error: argument --episodes: must be an integer >= 1, got '0'",
    ),
    "resume-without-checkpoint": (
        "train --resume run",
        "corridor-safe train: error: argument --resume: run holds no checkpoint.pt to resume from",
    ),
    "quantize-onto-itself": (
        "quantize --model fp32.onnx --out fp32.onnx",
        "corridor-safe quantize: error: --out fp32.onnx is the model being quantized; write the int8 file "
        "elsewhere",
    ),
    "missing-required-argument": (
        "quantize --out out.onnx",
        "corridor-safe quantize: error: the following arguments are required: --model",
    ),
}

WITHOUT = {"render-without-matplotlib": "matplotlib", "report-without-matplotlib": "matplotlib"}
WITHOUT["train-without-torch"] = "torch"


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A working directory holding the files the cases name."""
    monkeypatch.chdir(tmp_path)
    Path("truncated.onnx").write_bytes(FP32_ONNX.read_bytes()[:3000])
    Path("fp32.onnx").write_bytes(FP32_ONNX.read_bytes())
    archive = io.BytesIO()  # torch.save writes a zip archive; this one is cut short
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("checkpoint/data.pkl", bytes(2000))
    Path("truncated.pt").write_bytes(archive.getvalue()[:1000])
    Path("smoke.toml").write_text((CONFIG_DIR / "smoke.toml").read_text())
    Path("d_model.toml").write_text('d_model = "sixteen"\n')
    Path("actor_lr.toml").write_text("actor_lr = -1\n")
    Path("gamma.toml").write_text("gamma = 3\n")
    Path("typo.toml").write_text("actor_rl = 1e-3\n")
    Path("run").mkdir()
    (Path("run") / "progress.jsonl").write_text("")
    return tmp_path


def _files(root: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in root.rglob("*")}


@pytest.mark.parametrize("case", list(CASES))
def test_a_mistake_is_one_line_naming_the_argument_and_nothing_is_done(case, workdir, monkeypatch, capsys):
    command, expected = CASES[case]
    if case in WITHOUT:
        monkeypatch.setitem(sys.modules, WITHOUT[case], None)  # import fails as if not installed
    before = _files(workdir)
    assert main(command.split()) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    if expected.endswith("..."):
        assert lines[0].startswith(expected[:-3]), lines[0]
    else:
        assert lines[0] == expected
    assert captured.out == ""
    assert _files(workdir) == before  # nothing written


def test_help_shows_the_default_of_every_option(capsys):
    parser = build_parser()
    (commands,) = (a.choices for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in commands.items():
        text = sub.format_help()
        for action in sub._actions:
            if action.default is None or not action.option_strings or action.help == argparse.SUPPRESS:
                continue
            if action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction):
                continue  # an on/off flag (--help, --keep-training): off unless given
            assert f"(default: {action.default}" in " ".join(text.split()), (name, action.dest)


def test_errors_are_one_line_without_a_usage_block(capsys):
    assert main(["bench", "everything"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "corridor-safe bench: error: argument target: invalid choice: 'everything' "
        "(choose from 'sim', 'shield', 'act', 'train')"
    ]


def test_ctrl_c_is_one_line_and_status_130(monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(corridor_safe.cli, "evaluate_setting", interrupted)
    assert main(["evaluate", "--uavs", "2", "--episodes", "1"]) == 130
    assert capsys.readouterr().err.splitlines() == ["corridor-safe evaluate: interrupted"]
