"""Wobble and contact-event analysis of the orbiter's motion (paper §4.2, Fig. 7).

Pure numpy; streaming (constant memory): the detectors take chunks and keep only what an open
episode needs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.records import ContactEvent

F64 = NDArray[np.float64]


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
