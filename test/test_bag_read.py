"""The rig-bag reader's raw MCAP path (whole chunks, payloads gathered with numpy) against rosbags.

Reference: every message of the bag deserialised by ``rosbags``' own CDR deserialiser through its
per-message reader, grouped by stamp here; the fast path must give the same rows bit for bit, in
chunks of exactly ``chunk_samples`` (the last one excepted), and fall back to the per-message path
for bags it does not handle (sqlite3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orbiter_ros.adapters.bag import BagWriter, _mcap_chunks_in_order, _open_reader, _rows, iter_samples, typestore
from orbiter_ros.contract import CRANK_TOPIC, PRESSURES_TOPIC, PROBES_TOPIC

ROOT = Path(__file__).resolve().parent.parent
TOPICS = (CRANK_TOPIC, PRESSURES_TOPIC, PROBES_TOPIC)


def _reference(bag: Path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per topic: stamps (ns), positions, velocities, from rosbags' deserialiser message by message."""
    ts = typestore()
    r = _open_reader(bag)
    out: dict[str, list[tuple[int, list[float], list[float]]]] = {t: [] for t in TOPICS}
    try:
        conns = [c for c in r.connections if c.topic in TOPICS]
        for con, _t, raw in r.messages(connections=conns):
            m = ts.deserialize_cdr(raw, con.msgtype)
            out[con.topic].append((m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                                   list(m.position), list(m.velocity)))
    finally:
        r.close()
    return {t: (np.array([s for s, _, _ in v]), np.array([p for _, p, _ in v]), np.array([w for _, _, w in v]))
            for t, v in out.items()}


@pytest.mark.parametrize("first", [0, 64])
@pytest.mark.parametrize("name", ["steady-high-load-a", "startup"])
def test_fast_path_equals_rosbags(name: str, first: int) -> None:
    """Same rows as rosbags; chunks of 500 (``first_samples=64``: 64, 128, 256, then 500: the first storage chunk
    decoded in parts)."""
    bag = ROOT / "bags" / name
    r = _open_reader(bag)
    try:
        assert _mcap_chunks_in_order(r, TOPICS) is not None  # the bundled bags take the raw MCAP path
    finally:
        r.close()
    ref = _reference(bag)
    chunks = list(iter_samples(bag, TOPICS, chunk_samples=500, first_samples=first))
    head = [64, 128, 256] if first else []
    sizes = [len(c) for c in chunks]
    assert sizes[:len(head)] == head
    assert sizes[len(head):-1] == [500] * (len(chunks) - len(head) - 1) and 0 < sizes[-1] <= 500
    assert [c.index0 for c in chunks] == list(np.cumsum([0, *sizes[:-1]]))
    st = np.concatenate([c.stamp_ns for c in chunks])
    for t in TOPICS:
        s, p, v = ref[t]
        np.testing.assert_array_equal(st, s)
        np.testing.assert_array_equal(np.concatenate([c.position[t] for c in chunks]), p)
        if v.size:
            np.testing.assert_array_equal(np.concatenate([c.velocity[t] for c in chunks]), v)


def test_sqlite_takes_the_per_message_path(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 700
    st = 1_000_000_000 + np.arange(n, dtype=np.int64) * 925_926
    crank = rng.uniform(0, 6.28, n)
    om = rng.uniform(300, 400, n)
    pr = rng.uniform(1e5, 3e6, (n, 3))
    with BagWriter(tmp_path / "b", "sqlite3") as w:
        hc = w.add_joint_state_topic(CRANK_TOPIC, "crank", ("crank",), with_velocity=True)
        hp = w.add_joint_state_topic(PRESSURES_TOPIC, "fixed_scroll", ("a", "b", "c"))
        w.write_interleaved([hc, hp], st, [crank[:, None], pr], [om[:, None], None])
    r = _open_reader(tmp_path / "b")
    try:
        assert _mcap_chunks_in_order(r, (CRANK_TOPIC, PRESSURES_TOPIC)) is None
    finally:
        r.close()
    chunks = list(iter_samples(tmp_path / "b", (CRANK_TOPIC, PRESSURES_TOPIC), chunk_samples=256))
    assert [len(c) for c in chunks] == [256, 256, 188]
    np.testing.assert_array_equal(np.concatenate([c.stamp_ns for c in chunks]), st)
    np.testing.assert_array_equal(np.concatenate([c.crank_rad for c in chunks]), crank)
    np.testing.assert_array_equal(np.concatenate([c.omega_rad_s for c in chunks]), om)
    np.testing.assert_array_equal(np.concatenate([c.position[PRESSURES_TOPIC] for c in chunks]), pr)


@pytest.mark.parametrize("spacing", ["even", "uneven", "one"])
def test_rows_equal_the_fancy_index(spacing: str) -> None:
    """The message-payload gather (a strided copy when the offsets are evenly spaced) = ``a[start + arange(k)]``."""
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, 10_000, dtype=np.uint8)
    k = 37
    if spacing == "even":
        start = 11 + 120 * np.arange(60)
    elif spacing == "uneven":
        start = np.sort(rng.choice(10_000 - k, 60, replace=False))
    else:
        start = np.array([500])
    got = _rows(a, start.astype(np.int64), k)
    assert got.shape == (len(start), k) and got.flags.writeable
    np.testing.assert_array_equal(got, a[start[:, None] + np.arange(k)])


def test_mcap_record_scan_fields_and_short_records() -> None:
    """The compiled scan of a decompressed chunk: offsets, lengths, channel ids and log times of the Message
    records (other records skipped); Message records too short for a head (9 bytes each, the most a chunk can
    hold) are all returned, with channel and log time 0, for the reader to reject by length."""
    from orbiter_ros.adapters._mcap_scan import message_records

    def record(op: int, content: bytes) -> bytes:
        return bytes([op]) + len(content).to_bytes(8, "little") + content

    msg = (7).to_bytes(2, "little") + (1).to_bytes(4, "little") + (123456789).to_bytes(8, "little") \
        + (5).to_bytes(8, "little") + b"payload"
    raw = record(0x05, msg) + record(0x09, b"xyz") + record(0x05, msg)
    a = np.frombuffer(raw, dtype=np.uint8)
    recs = message_records(a)
    assert recs is not None
    o, ln, ch, lt = recs
    assert list(o) == [0, len(msg) + 9 + 12]
    assert list(ln) == [len(msg)] * 2 and list(ch) == [7, 7] and list(lt) == [123456789] * 2
    short = message_records(np.frombuffer(record(0x05, b"") * 100, dtype=np.uint8))
    assert short is not None
    assert [len(x) for x in short] == [100] * 4
    assert not short[1].any() and not short[2].any() and not short[3].any()
    assert message_records(a[:-3]) is None  # the last record runs past the end


def test_a_bag_folder_without_its_metadata_reads_from_its_mcap(tmp_path: Path) -> None:
    """A rosbag2 folder whose recording stopped before ``metadata.yaml`` was written (only the ``.mcap``), and the
    ``.mcap`` file given alone: the same samples as the complete bag (rosbags' own reader for the reference). Before:
    ``cannot read bag (FileNotFoundError: Expected metadata file ...)``."""
    import shutil

    from orbiter_ros.adapters.bag import bag_summary

    src = ROOT / "bags" / "startup"
    bare = tmp_path / "startup"
    bare.mkdir()
    (mcap,) = src.glob("*.mcap")
    shutil.copy(mcap, bare / mcap.name)
    ref = _reference(src)
    for bag in (bare, bare / mcap.name):
        s = bag_summary(bag)
        assert {t: s.topics[t].count for t in TOPICS} == {t: len(ref[t][0]) for t in TOPICS}
        chunks = list(iter_samples(bag, TOPICS, chunk_samples=500))
        for t in TOPICS:
            np.testing.assert_array_equal(np.concatenate([c.position[t] for c in chunks]), ref[t][1])


def test_a_changed_bit_in_a_chunk_is_found(tmp_path: Path) -> None:
    """The bags this project writes carry each MCAP chunk's CRC (rosbags writes 0, "none"): a bit changed in a
    chunk's compressed bytes is an error naming the damage and ``orbiter recover``, never rows that read back
    changed. Without the CRC, 47 of 100 such bits decoded into changed rows (the start-up bag, session 18)."""
    from bad_inputs import tiled_rig, write_rig_bag
    from rosutil import mcap_chunk_spans

    from orbiter_ros.errors import InputDataError

    bag = write_rig_bag(tmp_path / "bag", tiled_rig(3000))
    f = next(bag.glob("*.mcap"))
    data = f.read_bytes()
    want = _reference(bag)
    spans = mcap_chunk_spans(data)
    assert spans
    rng = np.random.default_rng(5)
    for _ in range(40):
        a, b = spans[int(rng.integers(len(spans)))]
        at = int(rng.integers(a + 60, b))  # past the chunk's head, in the compressed records
        bad = bytearray(data)
        bad[at] ^= 1 << int(rng.integers(8))
        f.write_bytes(bytes(bad))
        try:
            chunks = list(iter_samples(bag, TOPICS))
        except InputDataError as e:
            assert "damaged" in str(e) and "orbiter recover" in str(e), str(e)
            continue
        got = {t: np.concatenate([c.position[t] for c in chunks]) for t in TOPICS}
        assert all(np.array_equal(got[t], want[t][1]) for t in TOPICS), f"byte {at}: changed rows, no error"
    f.write_bytes(data)
    assert len(list(iter_samples(bag, TOPICS)))  # the bag itself reads


def lost_message_copy(src: Path, dst: Path, k: int) -> tuple[Path, str]:
    """A copy of the bag ``src`` (uncompressed chunks, their CRC zeroed: no CRC, as rosbags writes) in which the
    ``k``-th Message record of the first chunk has lost its opcode (0x05 -> 0x00, "unknown record": readers skip
    it by its length). Returns the copy's folder and the lost message's topic."""
    import struct

    from rosutil import copy_bag, mcap_chunk_spans

    f, topic_of = copy_bag(src, dst, compress=False)
    data = bytearray(f.read_bytes())
    a, _ = mcap_chunk_spans(bytes(data))[0]
    data[a + 9 + 24:a + 9 + 28] = b"\0\0\0\0"
    clen = struct.unpack_from("<I", data, a + 9 + 28)[0]
    o, seen = a + 9 + 40 + clen, 0
    while True:
        if data[o] == 0x05:
            seen += 1
            if seen == k:
                break
        o += 9 + struct.unpack_from("<Q", data, o + 1)[0]
    data[o] = 0x00
    f.write_bytes(bytes(data))
    return dst, topic_of[struct.unpack_from("<H", data, o + 9)[0]]


def test_a_message_the_reader_skips_is_an_error(tmp_path: Path) -> None:
    """A Message record whose opcode is damaged is skipped by rosbags' reader without a word (as by any MCAP
    reader: an unknown record); read to the end, each topic must give the count its index holds, so both
    readers (rosbags' per-message path, the node suite's; the replay's chunk path) name the damage. Before,
    ``iter_raw`` returned one message fewer and a replay called itself complete."""
    from orbiter_ros.adapters.bag import iter_raw
    from orbiter_ros.errors import InputDataError

    bag, topic = lost_message_copy(ROOT / "bags" / "steady-high-load-a", tmp_path / "lost", 1000)
    want = _reference(ROOT / "bags" / "steady-high-load-a")
    n = {t: len(v[0]) for t, v in want.items()}
    got: dict[str, int] = {}
    with pytest.raises(InputDataError) as e:
        for t, _ts, _raw in iter_raw(bag, TOPICS):
            got[t] = got.get(t, 0) + 1
    assert f"{topic} ended after {n[topic] - 1} of the {n[topic]} messages" in str(e.value), str(e.value)
    assert "damaged" in str(e.value) and "orbiter recover" in str(e.value)
    assert got[topic] == n[topic] - 1 and all(got[t] == n[t] for t in TOPICS if t != topic)  # all the others read
    with pytest.raises(InputDataError) as e2:
        list(iter_samples(bag, TOPICS))
    assert "orbiter recover" in str(e2.value) or topic in str(e2.value), str(e2.value)


def test_a_folder_that_is_no_bag_is_named_as_one(tmp_path: Path) -> None:
    """A folder of other files, or an empty one, given as the bag: "not a bag", and why (it was rosbags' "Expected
    metadata file 'DIR' does not exist", naming the folder as the missing file)."""
    from orbiter_ros.adapters.bag import bag_summary
    from orbiter_ros.errors import InputDataError

    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "notes.txt").write_text("rig log\n")
    for _ in ("with a text file", "empty"):
        with pytest.raises(InputDataError) as e:
            bag_summary(odd)
        assert str(e.value) == (f"{odd}: not a bag: a folder with no metadata.yaml and no .mcap/.db3 file (a "
                                "rosbag2 directory holds metadata.yaml and its .mcap or .db3 files)"), str(e.value)
        (odd / "notes.txt").unlink(missing_ok=True)


def test_the_mcap_file_of_a_bag_folder_reads_with_the_folder_s_metadata(tmp_path: Path) -> None:
    """The ``.mcap`` file of a complete rosbag2 folder, given instead of the folder: its ``custom_data`` (the rig-sim's
    ``synthetic`` tag among it, which ``bag-info`` shows) comes from the folder's metadata.yaml, as for the folder;
    the same file copied elsewhere alone has none (the MCAP file does not hold it)."""
    import shutil

    from orbiter_ros.adapters.bag import bag_summary

    src = ROOT / "bags" / "startup"
    (mcap,) = src.glob("*.mcap")
    folder, alone = bag_summary(src), bag_summary(mcap)
    assert folder.custom_data.get("synthetic") == "true" and alone.custom_data == folder.custom_data
    assert alone.message_count == folder.message_count
    shutil.copy(mcap, tmp_path / mcap.name)
    assert bag_summary(tmp_path / mcap.name).custom_data == {}
