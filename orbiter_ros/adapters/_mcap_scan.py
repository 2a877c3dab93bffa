"""The compiled record scan of a decompressed MCAP chunk (imported by the bag reader when it reads MCAP)."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True, nogil=True)
def mcap_message_records(a: NDArray[np.uint8], off_out: NDArray[np.int64], len_out: NDArray[np.int64],
                         chan_out: NDArray[np.uint16], logt_out: NDArray[np.uint64]) -> int:  # pragma: no cover
    """The Message records (opcode 0x05) among the records of a decompressed MCAP chunk ``a`` (each: opcode u8,
    content length u64 little endian, content): per message its byte offset, content length, channel id (u16 at
    content byte 0) and log time (u64 at content byte 6), into the ``*_out`` arrays; their number, or -1 if the
    last record runs past the end. A message whose content is too short for the two fields gets 0 for them (its
    length, below the 22 bytes of a Message head, is the caller's check)."""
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
            off_out[n] = off
            len_out[n] = ln
            c = np.uint16(0)
            t = np.uint64(0)
            if ln >= 14 and off + 23 <= end:
                c = np.uint16(a[off + 9]) | (np.uint16(a[off + 10]) << np.uint16(8))
                for k in range(8):
                    t |= np.uint64(a[off + 15 + k]) << np.uint64(8 * k)
            chan_out[n] = c
            logt_out[n] = t
            n += 1
        off += 9 + ln
    return n if off == end else -1


def message_records(a: NDArray[np.uint8]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.uint16],
                                                   NDArray[np.uint64]] | None:
    """:func:`mcap_message_records` of ``a`` into arrays it allocates: ``(offsets, lengths, channel ids, log
    times)`` of the Message records, or None if the last record runs past the end. Room for one record per 9
    bytes, the shortest record (opcode and length alone), so a malformed chunk cannot overrun them."""
    cap = a.shape[0] // 9 + 1
    o, ln = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    chan, logt = np.empty(cap, dtype=np.uint16), np.empty(cap, dtype=np.uint64)
    n = mcap_message_records(a, o, ln, chan, logt)
    return None if n < 0 else (o[:n], ln[:n], chan[:n], logt[:n])


def warm_up() -> None:
    """Load the compiled scan now (numba's first load in a process: ~0.3 s), with the array type the reader passes
    (read-only ``uint8``, from ``np.frombuffer`` of a chunk): one compiled specialisation, not two."""
    message_records(np.frombuffer(b"", dtype=np.uint8))
