"""The compiled byte assembly of a ``diagnostic_msgs/DiagnosticArray``'s statuses (CDR, little endian)."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True, nogil=True, inline="always")
def _align4(pos: int) -> int:  # pragma: no cover
    """``pos`` moved up to a multiple of 4, counted after the 4-byte encapsulation header."""
    return (pos - 4 + 3) // 4 * 4 + 4


@njit(cache=True, nogil=True, inline="always")
def _u32(out: NDArray[np.uint8], pos: int, v: int) -> None:  # pragma: no cover
    out[pos] = v & 0xFF
    out[pos + 1] = (v >> 8) & 0xFF
    out[pos + 2] = (v >> 16) & 0xFF
    out[pos + 3] = (v >> 24) & 0xFF


@njit(cache=True, nogil=True, inline="always")
def _string(out: NDArray[np.uint8], pos: int, blob: NDArray[np.uint8], start: int, n: int) -> int:  # pragma: no cover
    """A CDR string at ``pos``: aligned uint32 length (with the NUL), bytes, NUL; returns the next position."""
    pos = _align4(pos)
    _u32(out, pos, n + 1)
    pos += 4
    for k in range(n):
        out[pos + k] = blob[start + k]
    out[pos + n] = 0
    return pos + n + 1


@njit(cache=True, nogil=True)
def status_bytes(head: NDArray[np.uint8], blob: NDArray[np.uint8], starts: NDArray[np.int64],
                 lens: NDArray[np.int64], levels: NDArray[np.int64], n_values: NDArray[np.int64],
                 out: NDArray[np.uint8]) -> int:  # pragma: no cover
    """``head`` (the message up to the status count), then each status: its level byte (no alignment), name,
    message and hardware id strings, the key-value count (uint32), the key and value strings. A string is a
    uint32 length (aligned to 4; it counts the NUL), its bytes ``blob[starts[j]:starts[j] + lens[j]]`` and a NUL.
    ``out`` must be zeroed (the padding) and large enough; returns the message's length in bytes."""
    h = head.shape[0]
    out[:h] = head
    pos = h
    j = 0
    for i in range(levels.shape[0]):
        out[pos] = levels[i] & 0xFF
        pos += 1
        for p in range(3 + 2 * n_values[i]):
            if p == 3:  # after name, message and hardware id
                pos = _align4(pos)
                _u32(out, pos, n_values[i])
                pos += 4
            pos = _string(out, pos, blob, starts[j], lens[j])
            j += 1
        if n_values[i] == 0:
            pos = _align4(pos)
            _u32(out, pos, 0)
            pos += 4
    return pos
