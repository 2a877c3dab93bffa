"""The compiled record scan of a decompressed MCAP chunk (imported by the bag reader when it reads MCAP)."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True, nogil=True)
def mcap_message_offsets(a: NDArray[np.uint8], out: NDArray[np.int64]) -> int:  # pragma: no cover (compiled)
    """Byte offsets (into ``out``) of the Message records (opcode 0x05) among the records of a decompressed MCAP
    chunk ``a`` (each: opcode u8, content length u64 little endian, content); their number, or -1 if the last
    record runs past the end."""
    end = a.shape[0]
    off = np.int64(0)
    n = 0
    while off < end:
        if off + 9 > end:
            return -1
        ln = np.int64(0)
        for k in range(8):
            ln |= np.int64(a[off + 1 + k]) << (8 * k)
        if ln < 0 or ln > end:
            return -1
        if a[off] == 0x05:
            out[n] = off
            n += 1
        off += 9 + ln
    return n if off == end else -1
