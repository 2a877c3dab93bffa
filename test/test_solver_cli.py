"""``orbiter simulate``: output columns, contacts activate on the reference design, bad loads CSV."""

from __future__ import annotations

import numpy as np

from orbiter_ros.cli import main
from orbiter_ros.cli.simulate import OUT_COLUMNS


def test_simulate_writes_csv_and_plot(tmp_path, capsys):
    out, png = tmp_path / "r.csv", tmp_path / "w.png"
    assert main(["simulate", "--revs", "2", "--out", str(out), "--plot", str(png)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert tuple(header) == OUT_COLUMNS
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.all(np.isfinite(data))
    lam = data[:, header.index("lambda_tip_N")] + data[:, header.index("lambda_thrust_N")]
    assert lam.max() > 0  # tip or thrust contact activates, as in the paper's case study
    assert png.stat().st_size > 10_000


def test_simulate_bad_loads_csv(tmp_path, capsys):
    p = tmp_path / "loads.csv"
    p.write_text("crank_rad,Fz_N,Mx_Nm\n0,1,2\n0.1,1,2\n")
    assert main(["simulate", "--loads", str(p)]) == 2
    assert "My_Nm" in capsys.readouterr().err
    p.write_text("crank_rad,Fz_N,Mx_Nm,My_Nm\n0,1,2,3\n0.1,nan,2,3\n")
    assert main(["simulate", "--loads", str(p)]) == 2
    err = capsys.readouterr().err
    assert "row 3" in err and "Fz_N" in err


def test_the_help_examples_run_as_pasted(tmp_path, capsys, monkeypatch):
    """Each example of ``orbiter simulate --help``, in order, as a user pastes it (relative paths, in a fresh
    directory): each exits 0 and writes what it names (the first once lacked ``--synthetic`` and was refused). The
    paper's scheme, offered "for comparison", says on stderr that its results are not physical; the default does
    not."""
    import shlex

    from orbiter_ros.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    epilog = sub.choices["simulate"].epilog  # type: ignore[attr-defined]
    examples = [ln.split("#")[0].strip() for ln in epilog.splitlines() if ln.strip().startswith("orbiter ")]
    assert len(examples) == 3, epilog
    monkeypatch.chdir(tmp_path)
    for ex in examples:
        argv = shlex.split(ex)[1:]
        assert main(argv) == 0, (ex, capsys.readouterr().err)
        err = capsys.readouterr().err
        paper = "--scheme paper" in ex
        assert ("warning: the 'paper' scheme" in err and "not physical" in err) == paper, (ex, err)
        for flag in ("--out", "--plot"):
            if flag in argv:
                assert (tmp_path / argv[argv.index(flag) + 1]).stat().st_size > 0, ex
