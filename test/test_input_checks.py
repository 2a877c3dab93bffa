"""The pipeline's plausibility checks of rig data that is well formed but in the wrong unit
(``orbiter_ros.pipeline``): the shaft speed against the crank angle's own advance, the pressures' range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orbiter_ros.errors import InputDataError
from orbiter_ros.pipeline import SpeedUnitCheck, check_pressures

RATE_HZ = 1080.0


def _startup(n: int = 3000, lag_s: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A start-up from rest: 0 -> 60 Hz in 1.5 s; the angle integrates the true speed, the recorded speed lags it
    by a first-order filter of ``lag_s`` (as a rig's speed channel may); stamps (ns), angle in [0, 2π), speed."""
    t = np.arange(n) / RATE_HZ
    w = 2 * np.pi * 60.0 * np.clip(t / 1.5, 0, 1)
    th = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) / RATE_HZ)])
    a = math.exp(-1 / (RATE_HZ * lag_s))
    rec = np.empty(n)
    rec[0] = w[0]
    for i in range(1, n):
        rec[i] = a * rec[i - 1] + (1 - a) * w[i]
    return (t * 1e9).astype(np.int64) + 1_700_000_000_000_000_000, np.mod(th, 2 * np.pi), rec


def _feed(chk: SpeedUnitCheck, st: np.ndarray, th: np.ndarray, om: np.ndarray, cuts: list[int]) -> str | None:
    """The samples in chunks cut at ``cuts``, each sample with the one before it (the first has none)."""
    th_p, om_p, st_p = (np.concatenate([[v[0]], v[:-1]]) for v in (th, om, st))
    valid = np.arange(len(st)) > 0
    for a, b in zip([0, *cuts], [*cuts, len(st)], strict=True):
        err = chk.update(st[a:b], th[a:b], th_p[a:b], om[a:b], om_p[a:b], (st[a:b] - st_p[a:b]) * 1e-9, valid[a:b])
        if err:
            return err
    return None


@pytest.mark.parametrize("cuts", [[], [1, 2, 3, 700], list(range(7, 3000, 7))])
def test_speed_unit_check_passes_a_lagging_startup_and_names_the_units(cuts: list[int]) -> None:
    """A start-up whose speed channel lags by 10 ms passes; the same speed in Hz, rpm and deg/s is refused, each
    named, at the same sample whatever the chunks; the ratio is the unit's factor."""
    st, th, om = _startup()
    assert _feed(SpeedUnitCheck(), st, th, om, cuts) is None
    msgs = []
    for factor, unit, ratio in ((1 / (2 * math.pi), "in Hz", 2 * math.pi), (60 / (2 * math.pi), "in rpm", 0.1047),
                                (180 / math.pi, "in deg/s", math.pi / 180), (3.0, "a scaling error", 1 / 3)):
        err = _feed(SpeedUnitCheck(), st, th, om * factor, cuts)
        assert err is not None and unit in err and "/rig/crank" in err, (unit, err)
        got = float(err.split("advances ")[1].split(" times")[0])
        assert got == pytest.approx(ratio, rel=0.05), (unit, got)  # (the lag: +2.5 % at the ramp's 15 Hz)
        msgs.append(err)
    whole = [_feed(SpeedUnitCheck(), st, th, om * f, []) for f in (1 / (2 * math.pi), 60 / (2 * math.pi))]
    assert msgs[:2] == whole  # (the stamp it names included)


@pytest.mark.parametrize("cuts", [[], [1, 2, 3, 700], list(range(7, 3000, 7))])
def test_speed_unit_check_names_an_angle_in_revolutions_or_running_backwards(cuts: list[int]) -> None:
    """The same lagging start-up with its crank angle in revolutions, or counting backwards (an encoder the other
    way round): the angle never advances 5-170 deg per sample, so before neither was decided; now each is named,
    with the ratio, at the same sample whatever the chunks."""
    st, th, om = _startup()
    for angle, words, ratio in ((th / (2 * math.pi), "in revolutions (0 to 1) rather than rad", 1 / (2 * math.pi)),
                                (np.mod(-th, 2 * np.pi), "runs backwards against the shaft speed", -1.0)):
        err = _feed(SpeedUnitCheck(), st, angle, om, cuts)
        assert err is not None and words in err and "/rig/crank" in err, err
        got = float(err.split("advances ")[1].split(" times")[0])
        assert got == pytest.approx(ratio, rel=0.05), got
        assert err == _feed(SpeedUnitCheck(), st, angle, om, [])  # (the stamp it names included)


def test_speed_unit_check_needs_a_moving_shaft() -> None:
    """At rest or below ~15 Hz (less than 5 deg per sample) nothing is decided, right or wrong."""
    st, th, om = _startup(400)  # 0 -> 4.3 Hz
    assert _feed(SpeedUnitCheck(), st, th, om / (2 * math.pi), []) is None


def test_pressures_in_bar_or_mpa_are_named() -> None:
    st = np.arange(3, dtype=np.int64) * 1_000_000
    names = ("t1", "backchamber")
    ok = np.array([[1.0e6, 2.1e6]] * 3)
    check_pressures(st, names, ok, "/rig/pressures")
    for bad, word in ((ok * [1, 1e-5], "below 5000 Pa"), (ok * [1e-6, 1], "below 5000 Pa"),
                      (ok * [1e2, 1], "above 2e+07 Pa")):
        with pytest.raises(InputDataError) as e:
            check_pressures(st, names, bad, "/rig/pressures")
        assert word in str(e.value) and "in bar, kPa, psi or MPa" in str(e.value), str(e.value)
