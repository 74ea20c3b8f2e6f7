"""The ``needle-gym`` command (needle_gym.cli): help for every subcommand, the pass-through of train/evaluate,
a tiny reproduction, and the console-script entry point declared in pyproject.toml."""

import importlib
import pathlib
import re
import sys
import types

import pytest

import needle_gym.rl
from needle_gym import cli

ROOT = pathlib.Path(__file__).resolve().parents[2]

#: key options of each subcommand (those of the scripts it replaced)
OPTIONS = {
    "reproduce": ["--runs", "--seed", "--sweep-runs", "--out", "--no-resume", "--no-figures", "--progress",
                  "--quiet", "--max-time", "--ray", "--ray-cpus"],
    "closed-loop": ["--runs", "--seed", "--out", "--no-policies", "--no-resume", "--no-figures", "--progress",
                    "--quiet", "--max-time", "--ray", "--ray-cpus"],
    "bench": ["--repeats", "--quick", "--json", "--progress", "--quiet"],
    "sweep-curvature": ["--runs", "--ratios", "--filters", "--scenarios", "--offline-only", "--loop-only", "--seed",
                        "--out", "--no-resume", "--progress", "--quiet", "--max-time", "--ray", "--summary-only"],
    "tune": ["--runs", "--settings"],
    "baselines": ["--runs", "--settings", "--out", "--no-resume", "--no-policies", "--only-policies"],
    "tune-stack": ["--runs", "--refine-runs", "--u-max", "--workers"],
    "stack": ["--runs", "--sweep-dir", "--baselines-dir", "--seed", "--out", "--no-resume", "--max-time", "--ray"],
    "target3d": ["--runs", "--scenarios", "--ratios", "--rows", "--seed", "--out", "--no-resume", "--no-figures",
                 "--progress", "--quiet", "--max-time", "--ray", "--ray-cpus"],
    "demo": [],
    "compile": [],
    "report": ["--results", "--docs", "--readme"],
}


def _help(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_top_level_help_lists_every_subcommand(capsys):
    out = _help(capsys, ["--help"])
    assert out.startswith("usage: needle-gym")
    for name in ["reproduce", "closed-loop", "demo", "bench", "train", "evaluate"]:
        assert f"\n    {name}" in out, name
    assert set(OPTIONS) == set(cli.SUBCOMMANDS)


@pytest.mark.parametrize("name", list(OPTIONS))
def test_subcommand_help_shows_its_options(capsys, name):
    out = _help(capsys, [name, "--help"])
    assert out.startswith(f"usage: needle-gym {name}")
    for option in OPTIONS[name]:
        assert option in out, option


@pytest.mark.parametrize("argv, option", [
    (["reproduce", "--runs", "1"], "--runs"),
    (["reproduce", "--sweep-runs", "0"], "--sweep-runs"),
    (["closed-loop", "--runs", "x"], "--runs"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["reproduce", "--max-time", "-1"], "--max-time"),
])
def test_bad_option_values_name_the_option(capsys, argv, option):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert option in capsys.readouterr().err


@pytest.mark.parametrize("name, func", [("train", "train_main"), ("evaluate", "evaluate_main")])
def test_train_and_evaluate_hand_the_rest_of_the_line_to_needle_gym_rl_cli(monkeypatch, name, func):
    calls = []
    fake = types.ModuleType("needle_gym.rl.cli")
    setattr(fake, func, lambda argv: calls.append(list(argv)) or 3)
    monkeypatch.setitem(sys.modules, "needle_gym.rl.cli", fake)
    monkeypatch.setattr(needle_gym.rl, "cli", fake, raising=False)
    assert cli.main([name, "--help", "--algo", "sac", "--hp", "a=1"]) == 3
    assert calls == [["--help", "--algo", "sac", "--hp", "a=1"]]


def test_train_help_shows_the_trainer_options(capsys):
    pytest.importorskip("needle_gym.rl.cli")
    out = _help(capsys, ["train", "--help"])
    for option in ["--algo", "--obs", "--filter", "--history", "--seed", "--n-timesteps", "--out", "--hp"]:
        assert option in out, option
    assert "usage:" in _help(capsys, ["evaluate", "--help"])


def test_tiny_reproduce_writes_the_tables(tmp_path, capsys):
    out = tmp_path / "paper"
    argv = ["reproduce", "--runs", "2", "--sweep-runs", "2", "--max-time", "0.5", "--no-figures", "--out", str(out)]
    assert cli.main(argv) == 0
    for table in ["table1.md", "table2.md", "table3.md", "table4.md", "tables.csv", "sensitivity.md"]:
        assert (out / table).stat().st_size > 0, table
    text = (out / "table3.md").read_text()
    assert "ASVD-UKF" in text and "2 runs per row" in text
    assert f"results in {out}/" in capsys.readouterr().out
    assert not list(out.glob("*.png"))


def test_console_script_names_an_importable_function():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        tomllib = pytest.importorskip("tomli")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    target = project["scripts"]["needle-gym"]
    assert target == "needle_gym.cli:main"
    module, _, attr = target.partition(":")
    func = getattr(importlib.import_module(module), attr)
    assert callable(func) and func is cli.main


_SYS_PATH_EDIT = re.compile(r"sys\.path\s*(\.(insert|append|extend)\b|\[|\+?=)")


def test_no_sys_path_manipulation_anywhere():
    offenders = []
    for path in sorted(ROOT.glob("*/**/*.py")):
        rel = str(path.relative_to(ROOT))
        if rel.startswith((".venv", "results")):
            continue
        if _SYS_PATH_EDIT.search(path.read_text(encoding="utf-8")):
            offenders.append(rel)
    assert not offenders, f"these files put directories on sys.path by hand: {offenders}"


def test_the_stack_command_refuses_validation_seeds_and_runs_a_short_table(tmp_path, capsys):
    assert cli.main(["stack", "--seed", "5000", "--runs", "2", "--out", str(tmp_path)]) == 2
    assert "test seeds" in capsys.readouterr().err
    assert cli.main(["stack", "--runs", "2", "--max-time", "1", "--out", str(tmp_path / "s"),
                     "--sweep-dir", str(tmp_path / "none"), "--baselines-dir", str(tmp_path / "none")]) == 0
    text = (tmp_path / "s" / "stack.md").read_text()
    assert "not measured" in text and "| u_max = 0.01 |" in text and text.count("\n| ") == 17


def test_progress_bars_follow_the_terminal_unless_told(monkeypatch, capsys):
    """Studies and the benchmark: bars when stderr is a terminal, none otherwise; ``--progress`` / ``--quiet``
    override either way, and together are refused."""
    import io

    from needle_gym.cli.arguments import show_progress
    from needle_gym.cli.main import build_parser

    class Tty(io.StringIO):
        def isatty(self):
            return True

    p = build_parser()
    for argv in (["closed-loop"], ["reproduce"], ["bench"], ["sweep-curvature"]):
        a = p.parse_args(argv)
        monkeypatch.setattr(sys, "stderr", Tty())
        assert show_progress(a) is True
        monkeypatch.setattr(sys, "stderr", io.StringIO())
        assert show_progress(a) is False
        assert show_progress(p.parse_args([*argv, "--progress"])) is True
        monkeypatch.setattr(sys, "stderr", Tty())
        assert show_progress(p.parse_args([*argv, "--quiet"])) is False
    monkeypatch.undo()
    with pytest.raises(SystemExit):
        p.parse_args(["closed-loop", "--progress", "--quiet"])
    assert "not allowed with argument" in capsys.readouterr().err
