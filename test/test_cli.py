"""The ``orbiter`` entry point: its help lists every subcommand without importing them, each subcommand's own
``--help`` works under both spellings, and an unknown command is one argparse error."""

from __future__ import annotations

import subprocess
import sys

import pytest

from orbiter_ros import cli


def test_top_level_help_imports_no_subcommand() -> None:
    """``orbiter --help`` lists every subcommand with its one-line help, the same text as the parser with every
    subcommand registered, and imports neither numpy nor numba nor any subcommand's module."""
    code = (
        "import contextlib, io, sys\n"
        "from orbiter_ros import cli\n"
        "out = io.StringIO()\n"
        "with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):\n"
        "    cli.main(['--help'])\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'numba') or\n"
        "               (m.startswith('orbiter_ros.cli.') and m != 'orbiter_ros.cli'))\n"
        "print(out.getvalue() + '\\nIMPORTED: ' + ' '.join(heavy))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    text, imported = p.stdout.rsplit("\nIMPORTED: ", 1)
    assert imported.strip() == "", imported
    flat = " ".join(text.split())  # argparse wraps the help lines to the terminal's width
    for name, summary in cli.SUBCOMMANDS:
        assert f"{name.replace('_', '-')} " in flat and summary in flat, name
    assert flat == " ".join(cli.build_parser().format_help().split())


@pytest.mark.parametrize("name", [n for n, _ in cli.SUBCOMMANDS])
def test_each_subcommand_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """``orbiter CMD --help`` (and the ``_`` alias) prints the subcommand's own usage and exits 0; its parser's
    one-line help in the full parser is the one listed by ``orbiter --help``."""
    dashed = name.replace("_", "-")
    for spelling in {dashed, name}:
        with pytest.raises(SystemExit) as e:
            cli.main([spelling, "--help"])
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert out.startswith(f"usage: orbiter {dashed} "), out[:200]  # argparse names the parser, not the alias
    full = cli.build_parser()
    sub = next(a for a in full._actions if a.dest == "command")
    listed = {c.dest: c.help for c in sub._choices_actions}  # type: ignore[attr-defined]
    assert listed[dashed] == dict(cli.SUBCOMMANDS)[name]


def test_unknown_command_is_one_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["replya"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'replya'" in err and "Traceback" not in err


def test_no_command_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 1
    assert "typical session:" in capsys.readouterr().out
