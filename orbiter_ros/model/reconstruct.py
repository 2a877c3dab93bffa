"""Causal, chunking-independent reconstruction of every chamber's pressure from the transducers.

Paper §4.2: "the pressures for all compression pockets and backchamber at any given crank
angle can be derived from these data". A pocket's pressure is a function of its *age* (crank
angle since its suction began; ``orbiter_ros.model.loads.TransducerMap``). At each sample:

- a chamber some transducer sees takes that reading (the mean of several);
- any other chamber takes the pressure at its age on the pressure-vs-age curve of the previous
  completed revolutions (0.5° age bins, the last reading of a bin wins), updated at every crank
  wrap-around with that revolution's readings; a reading leaves the curve after
  ``KEEP_REVOLUTIONS`` (2) revolutions, so a start-up's slow first revolutions do not linger in
  the bins that the rig's sampling at speed never revisits; before the first wrap-around, the curve of every
  reading so far, sample by sample (and a fallback pressure, e.g. suction, while no transducer has
  seen a chamber yet), except that the chambers open to a line take that line's pressure (suction
  annulus and suction pockets: the suction line; the discharge region: the discharge line), when
  the bag records it: the first revolution's curve has not seen every age yet and, in a start-up,
  is stale (``CausalReconstruction.pressures``).

So sample ``k``'s result depends only on samples ``<= k``: one sample per call (the ROS node) and
thousands per call (the offline replay) give identical numbers. The per-sample work is one
compiled kernel (numba) so a node can afford it at the rig's sample rate.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from orbiter_ros.errors import InputDataError

F64 = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


KEEP_REVOLUTIONS = 2
"""A reading stays in the pressure-vs-age curve for this many completed revolutions (then its bin is empty until
a transducer sees that age again). Without the limit, a start-up's slow first revolutions filled most bins and,
at speed, the rig's sampling (1080 Hz = 18 samples per revolution at 60 Hz, the same crank angles every
revolution) never refreshed them: the axial load 2.5 kN RMS off (~30 %) for seconds after the ramp. With 2:
50 N (steady bags: unchanged, 70-84 N). 1 and 4 do about as well (``test_startup_at_speed_curve_is_fresh``)."""
_LINE_NONE, _LINE_SUCTION, _LINE_DISCHARGE = 0, 1, 2
"""The line a chamber is open to (``CausalReconstruction.pressures``): none (a closed compression pocket), the
suction line (the suction annulus ``sa`` and the suction pockets ``s1, s2``), the discharge line (``d1, d2, dd,
ddd``)."""


@njit(cache=True)
def _ages(kind: int, off: float, th: float, theta_d: float, ncmax: int) -> float:
    """Age (rad) of the pocket in a channel of ``kind`` (0 ordinary, 1 discharge, 2 plenum) at crank ``th``."""
    if kind == 2:
        return 0.0
    if kind == 1:
        return (TWO_PI * ncmax if th >= theta_d else TWO_PI * (ncmax + 1)) + th
    return th + off


@njit(cache=True, inline="always")
def _interp1(x: float, xp: F64, fp: F64, n: int) -> float:
    """``np.interp(x, xp[:n], fp[:n])`` for a scalar ``x`` (``xp`` ascending, ``n >= 1``), the same arithmetic
    as numba's (NumPy's) without its two array allocations per call (which were most of the kernel's time)."""
    if n == 1:
        return fp[0]
    if x != x:
        return x
    if x > xp[n - 1]:
        return fp[n - 1]
    if x < xp[0]:
        return fp[0]
    lo = 0
    hi = n  # the last j with xp[j] <= x
    while lo < hi:
        mid = (lo + hi) >> 1
        if x >= xp[mid]:
            lo = mid + 1
        else:
            hi = mid
    j = lo - 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if r != r:
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if r != r and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


@njit(cache=True, nogil=True)
def _kernel(th: F64, ptr: F64, starts: F64, nstarts: NDArray[np.int64], index: NDArray[np.int64],
            kind: NDArray[np.int64], off: F64, theta_d: float, ncmax: int, age_bin: float,
            h_p: F64, h_age: F64, h_fill: NDArray[np.bool_], pend_bin: NDArray[np.int64], pend_age: F64,
            pend_p: F64, npend: int, has_curve: bool, prev_th: float, fallback: F64, use_fallback: bool,
            line_d: F64, use_line_d: bool, line: NDArray[np.int64], h_rev: NDArray[np.int64], rev: int, keep: int,
            xs: F64, ys: F64, nf: int, out: F64) -> tuple[int, bool, int, int, int]:
    """Fill ``out`` (n, channels); returns (pending count, has_curve, curve length, error sample or -1, completed
    revolutions).

    ``fallback``: the suction line, ``line_d``: the discharge line (per sample; used if ``use_*``); ``line``:
    per channel, the line it is open to (``_LINE_*``).

    ``h_rev``: per bin, the revolution count when its reading was taken; ``rev``: revolutions completed so far;
    a bin leaves the curve ``keep`` revolutions after its reading. ``xs, ys, nf``: the curve (ages ascending:
    bins are in age order) cached across calls; rebuilt whenever the history changes.
    """
    n, ntr = ptr.shape
    nch = kind.size
    nb = h_p.size
    s = np.zeros(nch)
    c = np.zeros(nch)
    for k in range(n):
        dirty = False
        t = th[k]
        if abs(t - prev_th) > math.pi:  # wrap-around: a revolution completed
            rev += 1
            for j in range(npend):
                b = pend_bin[j]
                h_p[b] = pend_p[j]
                h_age[b] = pend_age[j]
                h_fill[b] = True
                h_rev[b] = rev
            npend = 0
            has_curve = True  # from now on: the frozen curve of the completed revolutions
            dirty = True
        prev_th = t
        tm = t % TWO_PI
        s[:] = 0.0
        c[:] = 0.0
        for i in range(ntr):
            m = nstarts[i]
            lo = 0
            hi = m  # searchsorted right - 1 over starts[i, :m]
            while lo < hi:
                mid = (lo + hi) // 2
                if starts[i, mid] <= tm:
                    lo = mid + 1
                else:
                    hi = mid
            ch = index[i, lo - 1]
            if ch < 0:
                continue
            p = ptr[k, i]
            s[ch] += p
            c[ch] += 1.0
            a = _ages(kind[ch], off[ch], tm, theta_d, ncmax)
            b = min(int(a / age_bin), nb - 1)
            if npend >= pend_bin.size:
                return npend, has_curve, nf, -2, rev
            pend_bin[npend] = b
            pend_age[npend] = a
            pend_p[npend] = p
            npend += 1
            if not has_curve:  # first revolution: the curve of every reading so far
                h_p[b] = p
                h_age[b] = a
                h_fill[b] = True
                dirty = True
        if dirty:
            nf = 0
            for b in range(nb):
                if h_fill[b] and rev - h_rev[b] < keep:  # readings older than ``keep`` revolutions leave the curve
                    xs[nf] = h_age[b]
                    ys[nf] = h_p[b]
                    nf += 1
        if nf == 0:
            if not use_fallback:
                return npend, has_curve, nf, k, rev
            for j in range(nch):
                out[k, j] = fallback[k]
        else:
            for j in range(nch):
                out[k, j] = _interp1(_ages(kind[j], off[j], tm, theta_d, ncmax), xs, ys, nf)
        if not has_curve:  # first revolution: the line pressures for the regions open to the lines
            for j in range(nch):
                if line[j] == _LINE_SUCTION and use_fallback:
                    out[k, j] = fallback[k]
                elif line[j] == _LINE_DISCHARGE and use_line_d:
                    out[k, j] = line_d[k]
        for j in range(nch):
            if c[j] > 0:
                out[k, j] = s[j] / c[j]
    return npend, has_curve, nf, -1, rev


class CausalReconstruction:
    """Streaming reconstruction of every chamber's pressure (module docstring).

    ``tmap``: the design's ``orbiter_ros.model.loads.TransducerMap`` (``LoadModel.transducers``);
    ``transducers``: the transducer names in the column order of the pressures passed to
    :meth:`pressures`.
    """

    def __init__(self, tmap: object, transducers: tuple[str, ...], keep_revolutions: int = KEEP_REVOLUTIONS) -> None:
        from orbiter_ros.model.loads import _AGE_BIN

        tm = tmap
        self.channels: tuple[str, ...] = tm.channels  # type: ignore[attr-defined]
        names: tuple[str, ...] = tm.names  # type: ignore[attr-defined]
        self.transducers = tuple(transducers)
        ix = [names.index(t) for t in self.transducers]
        st = [tm.starts[i] for i in ix]  # type: ignore[attr-defined]
        idx = [tm.index[i] for i in ix]  # type: ignore[attr-defined]
        m = max(len(a) for a in st)
        self._starts = np.full((len(ix), m), np.inf)
        self._index = np.full((len(ix), m), -1, dtype=np.int64)
        self._nstarts = np.array([len(a) for a in st], dtype=np.int64)
        for r, (a, b) in enumerate(zip(st, idx, strict=True)):
            self._starts[r, :len(a)] = a
            self._index[r, :len(b)] = b
        self._kind = np.asarray(tm._kind, dtype=np.int64)  # type: ignore[attr-defined]
        suction = {c for c in self.channels if c == "sa" or (c[0] == "s" and c[1:].isdigit())}  # sa, s1, s2
        self._line = np.array([_LINE_DISCHARGE if k == 1 else _LINE_SUCTION if c in suction else _LINE_NONE
                               for c, k in zip(self.channels, self._kind, strict=True)], dtype=np.int64)
        self._off = np.asarray(tm._off, dtype=np.float64)  # type: ignore[attr-defined]
        g = tm.geometry  # type: ignore[attr-defined]
        self._theta_d, self._ncmax = float(g.theta_d), int(g.n_c_max)
        self._bin = float(_AGE_BIN)
        nb = int(tm.n_bins)  # type: ignore[attr-defined]
        self.h_p = np.zeros(nb)
        self.h_age = np.zeros(nb)
        self.h_fill = np.zeros(nb, dtype=bool)
        self.h_rev = np.zeros(nb, dtype=np.int64)
        self.revolutions = 0
        if keep_revolutions < 1:
            raise ValueError(f"keep_revolutions must be >= 1, got {keep_revolutions}")
        self.keep_revolutions = int(keep_revolutions)
        self._xs = np.zeros(nb)
        self._ys = np.zeros(nb)
        self._nf = 0
        self._pend_bin = np.zeros(4096, dtype=np.int64)
        self._pend_age = np.zeros(4096)
        self._pend_p = np.zeros(4096)
        self._npend = 0
        self.has_curve = False
        self._prev = math.nan

    def pressures(self, crank_rad: F64, p_transducers_pa: F64, fallback_pa: F64 | None = None,
                  discharge_pa: F64 | None = None) -> F64:
        """(n, channels) pressures (Pa, ``TransducerMap.channels`` order) from (n, transducers) readings.

        ``fallback_pa``: the suction line (n), ``discharge_pa``: the discharge line (n), both optional. Until the
        first revolution is complete, a chamber no transducer sees takes, if given, the line it is open to: the
        suction line in the suction annulus ``sa`` and the suction pockets ``s1, s2``, the discharge line in the
        discharge region (``d1, d2, dd, ddd``). The curve of the readings so far has not seen every age yet, and
        in a start-up (whose first revolution takes ~0.15 s while the pressures move by bars) what it has seen is
        stale: it extrapolated the over-compressed pocket's 38 bar into the 19.5 bar discharge region, which
        turned a −1.3 kN axial load into +1.5 kN. While no transducer has seen a chamber at all, every chamber
        takes the suction line.
        """
        th = np.ascontiguousarray(crank_rad, dtype=np.float64)
        ptr = np.ascontiguousarray(p_transducers_pa, dtype=np.float64)
        n = th.size
        need = self._npend + n * ptr.shape[1]
        if need > self._pend_bin.size:  # a slow shaft: one revolution spans many samples
            size = max(need, 2 * self._pend_bin.size)
            for name in ("_pend_bin", "_pend_age", "_pend_p"):
                old = getattr(self, name)
                new = np.zeros(size, dtype=old.dtype)
                new[:old.size] = old
                setattr(self, name, new)
        out = np.empty((n, len(self.channels)))
        prev = th[0] if math.isnan(self._prev) else self._prev
        fb = np.zeros(n) if fallback_pa is None else np.ascontiguousarray(fallback_pa, dtype=np.float64)
        fd = np.zeros(n) if discharge_pa is None else np.ascontiguousarray(discharge_pa, dtype=np.float64)
        self._npend, self.has_curve, self._nf, err, self.revolutions = _kernel(
            th, ptr, self._starts, self._nstarts, self._index, self._kind, self._off, self._theta_d, self._ncmax,
            self._bin, self.h_p, self.h_age, self.h_fill, self._pend_bin, self._pend_age, self._pend_p, self._npend,
            self.has_curve, prev, fb, fallback_pa is not None, fd, discharge_pa is not None, self._line, self.h_rev,
            self.revolutions, self.keep_revolutions, self._xs, self._ys, self._nf, out)
        if err == -2:
            raise InputDataError("transducer reconstruction: internal buffer overflow")
        if err >= 0:
            raise InputDataError(f"sample {err} of this chunk: no transducer has seen a chamber yet (all covered by "
                                 "wrap tips) and there is no 'suction' channel to fall back on")
        self._prev = float(th[-1])
        return out
