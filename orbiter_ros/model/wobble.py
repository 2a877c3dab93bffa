"""Wobble and contact-event analysis of the orbiter's motion (paper §4.2, Fig. 7).

numpy, and one numba kernel (the crank orders' sums); streaming (constant memory): the detectors take chunks and
keep only what an open episode needs.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from orbiter_ros.records import ContactEvent

F64 = NDArray[np.float64]
TWO_PI = 2.0 * math.pi


def tilt(q: F64) -> tuple[F64, F64]:
    """Tilt magnitude ``sqrt(θx² + θy²)`` (rad) and direction (rad) of the baseplate's highest point.

    A baseplate point ``(x, y)`` rises by ``y θx − x θy = (x, y)·(−θy, θx)``, so the highest point
    lies at angle ``atan2(θx, −θy)`` in the fixed x-y plane. ``q``: ``(N, 3)`` as ``(z_o, θx, θy)``.
    """
    thx, thy = q[:, 1], q[:, 2]
    return np.hypot(thx, thy), np.arctan2(thx, -thy)


class ContactEventDetector:
    """Detects contact episodes per family from the stream of resultant contact forces.

    An episode starts at the first sample whose force exceeds ``threshold_N`` and ends at the first
    sample at or below it; onset and release are reported at those samples' time and crank angle,
    with the episode's peak force. Chunks of any size give the same events (the state carries over).
    """

    def __init__(self, families: Sequence[str], threshold_N: float = 1e-6) -> None:
        self.families = tuple(families)
        self.threshold_N = float(threshold_N)
        n = len(self.families)
        self._open = np.zeros(n, dtype=bool)
        self._onset_t = np.zeros(n)
        self._onset_crank = np.zeros(n)
        self._peak = np.zeros(n)
        self._last_t = 0.0
        self._last_crank = 0.0
        self.counts = np.zeros(n, dtype=np.int64)

    def update(self, t_s: F64, crank_rad: F64, force_N: F64) -> list[ContactEvent]:
        """Feed ``N`` samples (``force_N``: ``(N, families)``); returns the episodes that ended."""
        events: list[ContactEvent] = []
        if len(t_s) == 0:
            return events
        on = force_N > self.threshold_N
        n = len(t_s)
        for f in np.flatnonzero(self._open | on.any(axis=0)):
            col = on[:, f]
            was = bool(self._open[f])
            prev = np.empty(n, dtype=bool)
            prev[0], prev[1:] = was, col[:-1]
            starts = np.flatnonzero(col & ~prev)  # onsets in this chunk
            ends = np.flatnonzero(~col & prev)  # releases: the first sample at or below the threshold
            fc = force_N[:, f]
            if was:  # the episode open from the previous chunk
                if ends.size == 0:
                    self._peak[f] = max(self._peak[f], float(fc.max()))
                    continue
                j = int(ends[0])
                if j:
                    self._peak[f] = max(self._peak[f], float(fc[:j].max()))
                events.append(ContactEvent(self.families[f], float(self._onset_t[f]), float(self._onset_crank[f]),
                                           float(t_s[j]), float(crank_rad[j]), float(self._peak[f])))
                ends = ends[1:]
            k = ends.size  # episodes opened and closed in this chunk: starts[:k] -> ends
            if k:
                peaks = np.maximum.reduceat(fc, np.column_stack([starts[:k], ends]).reshape(-1))[::2]
                fam = self.families[f]
                events.extend(ContactEvent(fam, float(t_s[a]), float(crank_rad[a]), float(t_s[b]), float(crank_rad[b]),
                                           float(pk)) for a, b, pk in zip(starts[:k].tolist(), ends.tolist(),
                                                                          peaks.tolist(), strict=True))
            self.counts[f] += k + int(was)
            if starts.size > k:  # one left open at the end of the chunk
                a = int(starts[k])
                self._onset_t[f], self._onset_crank[f] = t_s[a], crank_rad[a]
                self._peak[f] = float(fc[a:].max())
            self._open[f] = starts.size > k
        self._last_t, self._last_crank = float(t_s[-1]), float(crank_rad[-1])
        events.sort(key=lambda e: (e.release_t_s, e.family))
        return events

    def flush(self) -> list[ContactEvent]:
        """Close the episodes still open at the end of the stream (released at the last sample)."""
        events = []
        for f in np.flatnonzero(self._open):
            events.append(ContactEvent(self.families[f], float(self._onset_t[f]), float(self._onset_crank[f]),
                                       self._last_t, self._last_crank, float(self._peak[f])))
            self.counts[f] += 1
        self._open[:] = False
        return events


@njit(cache=True, nogil=True)
def _orders_kernel(th: F64, x: F64, st_f: F64, st_i: NDArray[np.int64], last_x: F64, last_e: F64, w_e: F64,
                   acc: F64, out_c: F64, out_r: NDArray[np.int64], out_n: NDArray[np.int64],
                   out_s: NDArray[np.int64]) -> tuple[int, int]:
    """:meth:`OrderAnalyzer.update`'s loop: the trapezoidal sums of ``x e^{-ikθ}`` over one-revolution windows.

    A window opens at the first sample of each revolution (the first sample past a revolution boundary) and spans
    exactly ``2π`` from it, its end interpolated; two can be open at once (one ending while the next has begun).
    State, carried over calls: ``st_f = (last θ, start θ of window 0, 1, radians covered by 0, 1)``,
    ``st_i = (have a last sample, open 0, 1, revolution 0, 1, pieces 0, 1)``, ``last_x`` ``(C,)``,
    ``last_e`` ``(2, K)`` (its ``e^{-ikθ}``, real and imaginary parts), ``w_e`` ``(2, 2, K)`` (the windows' start
    ``e^{-ikθ}``, also their end's), ``acc`` ``(2, 2, C, K)``. Writes each whole window's ``acc / π`` into
    ``out_c`` ``(R, 2, C, K)`` (its revolution, pieces and the index of the sample that completed it into ``out_r``,
    ``out_n``, ``out_s``); returns how many, and how many
    samples it took: it stops early, before a sample could end more windows than ``out_c`` has room for (two).
    """
    two_pi = 2.0 * np.pi
    tol = 1e-9 * two_pi
    nc, nk = acc.shape[2], acc.shape[3]
    e = np.empty((2, nk))
    cnt = 0
    cap = out_c.shape[0]
    for i in range(th.shape[0]):
        if cnt + 2 > cap:  # a sample ends at most the two open windows
            return cnt, i
        b = th[i]
        phi = b - two_pi * np.floor(b / two_pi)
        c1, s1 = np.cos(phi), -np.sin(phi)
        er, ei = c1, s1
        for k in range(nk):  # e^{-ikφ} = (e^{-iφ})^k
            e[0, k], e[1, k] = er, ei
            er, ei = er * c1 - ei * s1, er * s1 + ei * c1
        fin_b = True
        for c in range(nc):
            if not np.isfinite(x[i, c]):
                fin_b = False
        # a window opens at a revolution's first sample; the stream's first, only on the boundary itself
        opens = st_i[0] == 0 and abs(b - two_pi * np.floor(b / two_pi + 0.5)) <= 1e-12 * max(1.0, abs(b))
        if st_i[0] == 1:
            a = st_f[0]
            fin_a = True
            for c in range(nc):
                if not np.isfinite(last_x[c]):
                    fin_a = False
            if b < a or not (fin_a and fin_b):
                st_i[1] = 0  # the open windows are dropped
                st_i[2] = 0
            elif b > a:
                crossed = np.floor(b / two_pi) - np.floor(a / two_pi)
                if crossed > 1:  # a gap over a whole revolution: the open windows are dropped
                    st_i[1] = 0
                    st_i[2] = 0
                for w in range(2):
                    if st_i[1 + w] == 0:
                        continue
                    end = st_f[1 + w] + two_pi
                    v = b if b <= end else end
                    h = v - a
                    f = (v - a) / (b - a)
                    for c in range(nc):
                        wa = 0.5 * h * last_x[c]
                        wb = 0.5 * h * (last_x[c] + f * (x[i, c] - last_x[c]))
                        if b <= end:
                            for k in range(nk):
                                acc[w, 0, c, k] += wa * last_e[0, k] + wb * e[0, k]
                                acc[w, 1, c, k] += wa * last_e[1, k] + wb * e[1, k]
                        else:  # the window ends inside this interval: e^{-ik(start + 2π)} is the start's
                            for k in range(nk):
                                acc[w, 0, c, k] += wa * last_e[0, k] + wb * w_e[w, 0, k]
                                acc[w, 1, c, k] += wa * last_e[1, k] + wb * w_e[w, 1, k]
                    st_f[3 + w] += h
                    st_i[5 + w] += 1
                    if b >= end or abs(st_f[3 + w] - two_pi) <= tol:  # the window is done
                        if abs(st_f[3 + w] - two_pi) <= tol:
                            out_c[cnt] = acc[w] / np.pi
                            out_r[cnt], out_n[cnt], out_s[cnt] = st_i[3 + w], st_i[5 + w], i
                            cnt += 1
                        st_i[1 + w] = 0
                opens = crossed > 0  # b is the first sample of a revolution
        if opens and fin_b:
            w = 0 if st_i[1] == 0 else 1
            if st_i[1 + w] == 0:  # (both open cannot happen: a window ends before the next but one opens)
                st_i[1 + w], st_i[3 + w], st_i[5 + w] = 1, int(np.floor(b / two_pi + 1e-12)), 0
                st_f[1 + w], st_f[3 + w] = b, 0.0
                acc[w] = 0.0
                for k in range(nk):
                    w_e[w, 0, k], w_e[w, 1, k] = e[0, k], e[1, k]
        st_i[0] = 1
        st_f[0] = b
        for c in range(nc):
            last_x[c] = x[i, c]
        for k in range(nk):
            last_e[0, k], last_e[1, k] = e[0, k], e[1, k]
    return cnt, th.shape[0]


OUT_WINDOWS = 64
"""Whole windows the orders kernel writes per call at most (it stops and is called again): a fixed buffer, not one
as large as the chunk."""


@dataclass(frozen=True)
class OrderWindows:
    """The whole-revolution windows that one :meth:`OrderAnalyzer.update` completed, in stream order."""

    revolution: NDArray[np.int64]
    """``(n,)``: each window's revolution (the unwrapped crank angle's ``floor(θ / 2π)`` at its start)."""
    coefficients: NDArray[np.complex128]
    """``(n, max_order, channels)``: each window's ``c_k`` (the signal's unit)."""
    pieces: NDArray[np.int64]
    """``(n,)``: the sample intervals summed in each."""
    sample: NDArray[np.int64]
    """``(n,)``: the index, in the update's input, of the sample that completed each (the first at or past its
    end)."""
    def __len__(self) -> int:
        return int(self.revolution.shape[0])


class OrderAnalyzer:
    """Crank-angle orders of signals, revolution by revolution: streaming, constant memory.

    For each revolution ``n`` of the unwrapped crank angle ``θ``, a window from its first sample ``θ_n`` (the
    first at or past ``2πn``) over exactly one revolution, ``[θ_n, θ_n + 2π]``: the complex coefficients
    ``c_k = (1/π) ∫ x(θ) e^{-ikθ} dθ``, ``k = 1..max_order``, so that the signal over it is
    ``x ≈ mean + Σ_k |c_k| cos(kθ + arg c_k)`` (amplitude in the signal's unit, phase in rad of crank angle).
    The integral is the trapezoidal rule over the samples, the window's end interpolated linearly. With an integer
    number of evenly spaced samples per revolution the window spans whole sample intervals and this is the DFT,
    exact below the Nyquist order (half the samples per revolution) wherever the samples fall; with uneven
    sampling (a speed change), second order in the sample spacing.

    A window is kept when the samples cover it whole, forwards, with finite values; one cut by a gap (a step over
    a whole revolution), a backwards crank, a non-finite value or :meth:`break_stream` is dropped, and so is the
    stream's partial first revolution (a first sample on a boundary opens its window). The last ``keep`` windows'
    coefficients are kept; :meth:`average` is their synchronous (coherent) average: the part of the motion that
    repeats with the crank, without what does not. The loop is compiled (``_orders_kernel``).
    """

    def __init__(self, channels: int, max_order: int = 12, keep: int = 200) -> None:
        if channels < 1 or max_order < 1 or keep < 1:
            raise ValueError("channels, max_order and keep must be >= 1")
        self.channels = channels
        self.max_order = max_order
        self.revolutions: deque[tuple[int, NDArray[np.complex128], int]] = deque(maxlen=keep)
        """``(revolution, coefficients (max_order, channels), pieces summed)`` of the last whole revolutions; the
        pieces are the sample intervals in it (its samples, give or take one)."""
        self._f = np.zeros(5)  # the kernel's state (see _orders_kernel)
        self._i = np.zeros(7, dtype=np.int64)
        self._x = np.zeros(channels)
        self._e = np.zeros((2, max_order))
        self._we = np.zeros((2, 2, max_order))
        self._acc = np.zeros((2, 2, channels, max_order))
        self._out_c = np.empty((OUT_WINDOWS, 2, channels, max_order))  # the kernel's output, reused
        self._out_r = np.empty(OUT_WINDOWS, dtype=np.int64)
        self._out_n = np.empty(OUT_WINDOWS, dtype=np.int64)
        self._out_s = np.empty(OUT_WINDOWS, dtype=np.int64)

    def update(self, theta_cum_rad: F64, x: F64) -> OrderWindows:
        """Feed ``N`` samples: unwrapped crank angle (rad) and values ``(N, channels)``, in stream order. Returns
        the windows these samples completed (:func:`running_average` gives each one's average)."""
        th = np.ascontiguousarray(theta_cum_rad, dtype=np.float64).reshape(-1)
        xv = np.ascontiguousarray(x, dtype=np.float64).reshape(len(th), self.channels)
        parts: list[tuple[NDArray[np.int64], NDArray[np.complex128], NDArray[np.int64], NDArray[np.int64]]] = []
        i = 0
        while i < len(th):  # the kernel stops when its output buffer is full: emptied, it goes on
            n, took = _orders_kernel(th[i:], xv[i:], self._f, self._i, self._x, self._e, self._we, self._acc,
                                     self._out_c, self._out_r, self._out_n, self._out_s)
            if n:
                coef = (self._out_c[:n, 0] + 1j * self._out_c[:n, 1]).transpose(0, 2, 1)  # (n, K, C)
                self.revolutions.extend(zip(self._out_r[:n].tolist(), coef, self._out_n[:n].tolist(), strict=True))
                parts.append((self._out_r[:n].copy(), coef, self._out_n[:n].copy(), self._out_s[:n] + i))
            i += took
        if not parts:
            e = np.zeros(0, dtype=np.int64)
            return OrderWindows(e, np.zeros((0, self.max_order, self.channels), dtype=np.complex128), e, e)
        rev: NDArray[np.int64] = np.concatenate([p[0] for p in parts])
        coefs: NDArray[np.complex128] = np.concatenate([p[1] for p in parts])
        pieces: NDArray[np.int64] = np.concatenate([p[2] for p in parts])
        sample: NDArray[np.int64] = np.concatenate([p[3] for p in parts])
        return OrderWindows(rev, coefs, pieces, sample)

    @staticmethod
    def warm_up() -> None:
        """Load (or compile) the kernel now, not at the first chunk of a replay (numba loads it at its first call)."""
        OrderAnalyzer(1, 1, 1).update(np.array([0.0, 3.0, 6.3]), np.zeros((3, 1)))

    def break_stream(self) -> None:
        """The stream had a gap (no values for some samples): the revolutions being summed are dropped, and the
        next sample starts anew."""
        self._i[:3] = 0

    def average(self, last: int | None = None) -> tuple[NDArray[np.complex128], int, int] | None:
        """``(coefficients (max_order, channels), revolutions, fewest pieces in one)``: the coherent average of the
        last ``last`` (default all kept) whole revolutions; None before the first one."""
        revs = list(self.revolutions)[-last:] if last else list(self.revolutions)
        if not revs:
            return None
        c = np.mean(np.stack([r[1] for r in revs]), axis=0)
        return c, len(revs), min(r[2] for r in revs)


def running_average(coefficients: NDArray[np.complex128], pieces: NDArray[np.int64], keep: int, new: int
                    ) -> tuple[NDArray[np.complex128], NDArray[np.int64]]:
    """The synchronous average of the last ``keep`` windows up to and including each of the last ``new`` of
    ``coefficients`` ``(m + new, max_order, channels)`` (:attr:`OrderWindows.coefficients` in stream order, the ``m``
    before them as history: only the last ``keep - 1`` matter), and the fewest ``pieces`` among each one's windows:
    ``((new, max_order, channels), (new,))``, what :meth:`OrderAnalyzer.average` gave just after each window."""
    c = np.asarray(coefficients, dtype=np.complex128)
    p = np.asarray(pieces, dtype=np.int64)
    m = c.shape[0] - new
    if new <= 0:
        return c[:0], p[:0]
    cs = np.concatenate([np.zeros((1, *c.shape[1:]), dtype=np.complex128), np.cumsum(c, axis=0)])
    g = np.arange(m, m + new)  # each new window's place
    lo = np.maximum(0, g + 1 - keep)
    avg = (cs[g + 1] - cs[lo]) / (g + 1 - lo)[:, None, None]
    padded = np.concatenate([np.full(keep - 1, np.iinfo(np.int64).max, dtype=np.int64), p])
    fewest = np.lib.stride_tricks.sliding_window_view(padded, keep).min(axis=1)[m:]
    return avg, fewest


def tilt_ellipse_semi_major(c_x: NDArray[np.complex128], c_y: NDArray[np.complex128]) -> NDArray[np.float64]:
    """The largest tilt of one crank order (the unit of ``c_x``, ``c_y``: rad for rad).

    The order-``k`` part of the tilt, ``(θx, θy) = Re(c e^{ikθ})`` with ``c = (c_x, c_y)`` (:class:`OrderAnalyzer`'s
    coefficients of ``θx`` and ``θy``), traces an ellipse; ``|θ|² = (|c|² + Re(c·c e^{2ikθ})) / 2`` with
    ``c·c = c_x² + c_y²`` (no conjugate), so its semi-major axis is ``√((|c_x|² + |c_y|² + |c_x² + c_y²|) / 2)``: the
    amplitude of a circular wobble, ``|c_x|`` of a rocking about one axis.
    """
    cx, cy = np.asarray(c_x, dtype=np.complex128), np.asarray(c_y, dtype=np.complex128)
    return np.sqrt(0.5 * (np.abs(cx) ** 2 + np.abs(cy) ** 2 + np.abs(cx * cx + cy * cy)))
