"""The ``kestrel`` CLI follows the conventions: ``--version``; a bad argument of any subcommand
is exit 2 and one line on stderr naming the subcommand (nothing on stdout, no run directory
left behind); user text is printed as given (no markup, no wrapping); one output-directory
flag (``--out``; train keeps ``--run-dir``); ``--log-level`` where logs are written; the
``--connect`` examples reach a default ``kestrel bridge``."""
from __future__ import annotations

import argparse
import importlib
import re

import pytest

from mission import cli

SUBCOMMANDS = [name for name, _, _ in cli.COMMANDS]


def _main(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:  # argparse's own errors and --version
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _parser(sub: str) -> argparse.ArgumentParser:
    module = dict((n, m) for n, m, _ in cli.COMMANDS)[sub]
    p = argparse.ArgumentParser(prog=f"kestrel {sub}")
    importlib.import_module(module).add_arguments(p)
    return p


def test_version(capsys):
    code, out, err = _main(capsys, "--version")
    assert code == 0 and re.fullmatch(r"kestrel \d+\.\d+\.\d+\S*\n", out), (out, err)


@pytest.mark.parametrize("sub", SUBCOMMANDS)
def test_an_unknown_flag_is_exit_2_named_for_the_subcommand(capsys, sub):
    code, out, err = _main(capsys, sub, "--no-such-flag")
    assert code == 2 and out == ""
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"kestrel {sub}: error: "), err
    # (report and proxy first miss their required arguments)
    assert "--no-such-flag" in last or "arguments are required" in last, last
    assert err.startswith(f"usage: kestrel {sub} ")


BAD_VALUES = {
    "bridge": (["--param", "X=abc"], "--param 'X=abc'"),
    "fly": (["--episodes", "0", "--no-detector"], "--episodes must be >= 1"),
    "train": (["--connect", "garbage"], "not a connection URL"),
    "report": (["no-such-run-dir"], "no-such-run-dir"),
    "endurance": (["--minutes", "0", "--no-detector"], "--minutes"),
    "compare": (["--mission", "no-such-mission"], "no mission 'no-such-mission'"),
    "proxy": (["--listen", "udpin:127.0.0.1:1", "--to", "nonsense"], "--to"),
    "check": (["--wait-s", "0"], "--wait-s"),
}


@pytest.mark.parametrize("sub", SUBCOMMANDS)
def test_a_bad_value_is_exit_2_one_line_on_stderr_and_no_run_directory(
        capsys, tmp_path, monkeypatch, sub):
    args, needle = BAD_VALUES[sub]
    monkeypatch.chdir(tmp_path)
    code, out, err = _main(capsys, sub, *args)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert out == "" and len(lines) == 1, (out, err)
    assert lines[0].startswith(f"kestrel {sub}: ") and needle in lines[0], lines[0]
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == [], "an argument error left files behind"


def test_user_text_is_printed_as_given_unwrapped(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "40")
    long = "cfg/[bold]x" + "-very-long" * 12 + ".toml"
    code, out, err = _main(capsys, "train", "--config", long)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and long in err, err  # brackets kept, one line past 40 columns


def test_fly_refuses_a_world_with_connect(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _main(capsys, "fly", "--world", "complex", "--connect",
                           "udpout:127.0.0.1:14599", "--no-detector")
    assert code == 2 and "drop --world" in err and "--world complex" in err
    assert list(tmp_path.iterdir()) == []
    code, out, err = _main(capsys, "endurance", "--world", "complex", "--connect",
                           "udpout:127.0.0.1:14599", "--no-detector")
    assert code == 2 and "drop --world" in err
    assert list(tmp_path.iterdir()) == []


def test_one_output_directory_flag():
    for sub in ("fly", "endurance", "compare", "report", "train"):
        assert _parser(sub).parse_args(["--out", "D"] + (["r"] if sub == "report" else [])).__dict__[
            "run_dir" if sub == "train" else "out"] == "D", sub
    assert _parser("train").parse_args(["--run-dir", "D"]).run_dir == "D"  # the old name


@pytest.mark.parametrize("sub", ["train", "fly", "endurance", "compare", "bridge"])
def test_log_level_where_logs_are_written(sub):
    assert _parser(sub).parse_args(["--log-level", "debug"]).log_level == "debug"


@pytest.mark.parametrize("sub", ["fly", "endurance"])
def test_the_connect_example_reaches_a_default_bridge(sub):
    """A default `kestrel bridge` sends to 127.0.0.1:14540 (PX4 SITL's way): the example
    must listen there (udpin on that port), not send to it."""
    from sim_bridge.config import PX4_SITL_URLS
    action = next(a for a in _parser(sub)._actions if "--connect" in a.option_strings)
    examples = re.findall(r"udp(?:in|out):[\w.]+:\d+", action.help)
    default_port = PX4_SITL_URLS[0].rsplit(":", 1)[1]
    assert PX4_SITL_URLS[0].startswith("udpout:")
    assert f"udpin:0.0.0.0:{default_port}" in examples, action.help
    assert f"udpout:127.0.0.1:{default_port}" not in examples


def _check_report():
    from mission.check.registry import CheckResult, Outcome
    from mission.check.report import RunReport
    ok = CheckResult("heartbeat_rate", "identity", "d", Outcome.PASSED, "about 1 Hz",
                     "STATUSTEXT '[bold]armed[/bold] [x]'", 0.1)
    bad = CheckResult("param_set", "parameters", "d", Outcome.FAILED, "PARAM_VALUE [1]",
                      "nothing", 0.1)
    return RunReport("udpin:0.0.0.0:14540", {}, [ok, bad])


def test_check_prints_what_the_vehicle_said_as_it_is(capsys):
    from mission.check.report import print_table
    print_table(_check_report())
    out = capsys.readouterr().out
    assert "[bold]armed[/bold]" in " ".join(out.split()) or "[bold]armed" in out, out
    assert "[x]" in out and "PARAM_VALUE [1]" in out


def test_check_quiet_prints_the_failures_and_the_summary(capsys):
    from mission.check.report import print_table
    print_table(_check_report(), quiet=True)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("FAIL  parameters/param_set") and len(lines) == 2
    assert "1 passed, 1 failed" in lines[-1]
    assert _parser("check").parse_args(["--quiet"]).quiet
