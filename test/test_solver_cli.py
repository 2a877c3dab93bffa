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
