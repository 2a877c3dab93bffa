"""``orbiter recover``: the complete part of an MCAP recording cut short, checked against rosbags' reading of the
whole recording (every recovered message is the original's, byte for byte, in order; whole samples only)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from rosutil import copy_bag, mcap_chunk_spans, stamp

from orbiter_ros.cli import main
from orbiter_ros.cli._common import bundled_bags_dir

BAG = "startup"  # two MCAP chunks (bytes 43-230,914 and 340,079-439,327), then the indexes and summary


def _messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log_time_ns, raw CDR)] in the bag's order, read with rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list[tuple[int, bytes]]] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for con, t, raw in r.messages():
            out.setdefault(con.topic, []).append((t, bytes(raw)))
    return out


def _cut(tmp_path: Path, fraction: float) -> Path:
    """A copy of the bundled bag's folder whose .mcap keeps only its first ``fraction`` of bytes (no metadata.yaml:
    rosbag2 writes it at the close, which a killed recording never reached)."""
    src = next((bundled_bags_dir() / BAG).glob("*.mcap"))
    data = src.read_bytes()
    d = tmp_path / f"cut{int(fraction * 100)}"
    d.mkdir()
    (d / src.name).write_bytes(data[: int(len(data) * fraction)])
    return d


@pytest.fixture(scope="module")
def original() -> dict[str, list[tuple[int, bytes]]]:
    return _messages(bundled_bags_dir() / BAG)


@pytest.mark.parametrize("fraction", [0.5, 0.85, 0.95])  # after chunk 1, inside chunk 2, in the summary
def test_recovers_the_complete_part(tmp_path: Path, capsys: pytest.CaptureFixture[str], fraction: float,
                                    original: dict[str, list[tuple[int, bytes]]]) -> None:
    cut = _cut(tmp_path, fraction)
    # before: the cut recording cannot be read, and the error says what to do
    assert main(["bag-info", str(cut)]) == 2
    err = capsys.readouterr().err
    assert "cut short" in err and "orbiter recover" in err and "Traceback" not in err, err
    assert main(["recover", str(cut), str(tmp_path / "rec"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["stopped"] and rep["bytes_read"] < rep["bytes_total"], rep
    # the messages left out (the last sample's, incomplete) are in the JSON as in the terminal line
    assert main(["recover", str(cut), str(tmp_path / "rec-line")]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert (f"; {rep['dropped']} message(s) of the last sample(s)" in line) == (rep["dropped"] > 0), (line, rep)
    got = _messages(tmp_path / "rec")
    assert set(got) == set(original)
    total = sum(len(v) for v in original.values())
    n = sum(len(v) for v in got.values())
    assert n == rep["messages"] and (0 < n < total if fraction < 0.9 else n == total), (n, total)
    for topic, msgs in got.items():
        assert msgs == original[topic][: len(msgs)], topic  # the original's first messages, byte for byte
    # whole samples: every rig topic ends at the same stamp, so the recovered bag keeps the contract
    rig = [t for t in got if t.startswith("/rig/")]
    counts = {t: len(got[t]) for t in rig}
    assert len(set(counts.values())) == 1, counts
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    last = {t: stamp(ts.deserialize_cdr(got[t][-1][1], "sensor_msgs/msg/JointState")) for t in rig}
    assert len(set(last.values())) == 1, last
    assert main(["bag-info", str(tmp_path / "rec")]) == 0, capsys.readouterr().out
    out = capsys.readouterr().out
    assert "contract: OK" in out, out


def test_a_complete_recording_is_copied_whole(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              original: dict[str, list[tuple[int, bytes]]]) -> None:
    assert main(["recover", str(bundled_bags_dir() / BAG), str(tmp_path / "rec")]) == 0
    cap = capsys.readouterr()
    assert "the file was complete" in cap.out and "was complete" in cap.err
    assert _messages(tmp_path / "rec") == original


def test_nothing_whole_and_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = next((bundled_bags_dir() / BAG).glob("*.mcap"))
    (tmp_path / "head").mkdir()
    (tmp_path / "head" / "x.mcap").write_bytes(src.read_bytes()[:200])  # the header, no complete chunk
    assert main(["recover", str(tmp_path / "head"), str(tmp_path / "rec")]) == 2
    err = capsys.readouterr().err
    assert "not one complete message" in err and "Traceback" not in err, err
    assert not (tmp_path / "rec").exists()  # nothing left behind
    (tmp_path / "taken").mkdir()
    assert main(["recover", str(bundled_bags_dir() / BAG), str(tmp_path / "taken")]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["recover", str(tmp_path / "nope"), str(tmp_path / "rec2")]) == 2
    assert "no such bag" in capsys.readouterr().err
    (tmp_path / "twice").mkdir()
    shutil.copy(src, tmp_path / "twice" / "a.mcap")
    shutil.copy(src, tmp_path / "twice" / "b.mcap")
    assert main(["recover", str(tmp_path / "twice"), str(tmp_path / "rec3")]) == 2
    assert "one .mcap file (found: a.mcap, b.mcap)" in capsys.readouterr().err


def test_a_type_the_typestore_does_not_know(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A rig's own message type (with a std_msgs/Header inside) is carried over from the recording's schema."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg("std_msgs/Header header\nstring text\nint32 n", "rig_msgs/msg/Note"))
    note, hdr, time = (ts.types[n] for n in ("rig_msgs/msg/Note", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/rig/notes", "rig_msgs/msg/Note", typestore=ts)
        for i in range(50):
            w.write(c, 1000 + i, ts.serialize_cdr(note(header=hdr(stamp=time(sec=i, nanosec=0), frame_id="rig"),
                                                       text=f"note {i}", n=i), "rig_msgs/msg/Note"))
    f = next((tmp_path / "b").glob("*.mcap"))
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / f.name).write_bytes(f.read_bytes()[: f.stat().st_size - 300])  # the summary and footer gone
    assert main(["recover", str(tmp_path / "cut" / f.name), str(tmp_path / "rec")]) == 0, capsys.readouterr().err
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "rec"]) as r:  # the recovered bag's own definition: no typestore given
        msgs = [r.deserialize(raw, con.msgtype) for con, _t, raw in r.messages()]
    assert [(m.text, m.n, m.header.stamp.sec) for m in msgs] == [(f"note {i}", i, i) for i in range(50)]


def test_progress_goes_forward_over_both_passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from orbiter_ros.adapters import recover

    monkeypatch.setattr(recover, "PROGRESS_EVERY_B", 10_000)
    cut = _cut(tmp_path, 0.85)
    size = next(cut.glob("*.mcap")).stat().st_size
    seen: list[int] = []
    recover.recover_mcap(cut, tmp_path / "rec", progress=seen.append)
    assert seen == sorted(seen) and len(seen) >= 2, seen  # one bar, never backwards, over the two passes
    assert seen[0] <= size < seen[-1] <= 2 * size, (seen, size)


def _recovered(tmp_path: Path, capsys: pytest.CaptureFixture[str], bag: Path, name: str
               ) -> tuple[dict[str, object], str, dict[str, list[tuple[int, bytes]]]]:
    assert main(["recover", str(bag), str(tmp_path / name), "--json"]) == 0, capsys.readouterr().err
    rep = json.loads(capsys.readouterr().out)
    assert main(["recover", str(bag), str(tmp_path / f"{name}-line")]) == 0
    return rep, capsys.readouterr().out.splitlines()[0], _messages(tmp_path / name)


def _prefix_of(got: dict[str, list[tuple[int, bytes]]], original: dict[str, list[tuple[int, bytes]]]) -> int:
    for topic, msgs in got.items():
        assert msgs == original[topic][: len(msgs)], topic  # the original's first messages, byte for byte
    return sum(len(v) for v in got.values())


def test_a_damaged_record_in_a_chunk_stops_the_recovery(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        original: dict[str, list[tuple[int, bytes]]]) -> None:
    """A Message record whose length runs past its chunk (uncompressed chunks, CRC 0 as rosbags writes): the
    recovery keeps the whole samples before it and says where it stopped. ``mcap``'s own chunk reader ended the
    chunk there silently, and the recovery said "the file was complete" with the rest of that chunk missing."""
    import struct

    f, _ = copy_bag(bundled_bags_dir() / BAG, tmp_path / "plain", compress=False)
    data = bytearray(f.read_bytes())
    ch = [a for a, _ in mcap_chunk_spans(data)]
    assert len(ch) >= 2
    c2 = ch[1]
    data[c2 + 9 + 24:c2 + 9 + 28] = b"\0\0\0\0"  # no CRC
    clen = struct.unpack_from("<I", data, c2 + 9 + 28)[0]
    rec0 = c2 + 9 + 40 + clen  # the chunk's first record
    o, k = rec0, 0
    while k < 100:  # past its first 100 Message records, to the next one
        if data[o] == 0x05:
            k += 1
        o += 9 + struct.unpack_from("<Q", data, o + 1)[0]
    while data[o] != 0x05:
        o += 9 + struct.unpack_from("<Q", data, o + 1)[0]
    struct.pack_into("<Q", data, o + 1, 1 << 30)
    f.write_bytes(bytes(data))
    for cmd in (["bag-info", str(f.parent)], ["replay", str(f.parent), "--out", str(tmp_path / "o"), "--no-rrd",
                                             "--quiet"]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert "damaged" in err and "orbiter recover" in err and "Traceback" not in err, err
    rep, line, got = _recovered(tmp_path, capsys, f, "rec")
    assert "DamagedChunkError" in str(rep["stopped"]) and f"chunk at byte {c2}" in str(rep["stopped"]), rep
    assert rep["damaged_chunk_at"] == c2 and rep["damaged_chunk_kept"] == 100, rep  # the 101st was damaged
    assert "was complete" not in line and f"the chunk at byte {c2} is damaged" in line, line
    assert "its 100 message(s) before the damage are read" in line, line
    n = _prefix_of(got, original)
    assert n == rep["messages"]
    # the first chunk and the second's first 100 messages, less the sample the damage cut (whole samples only)
    (tmp_path / "head").mkdir()
    (tmp_path / "head" / "x.mcap").write_bytes(bytes(data[:c2]))
    head, _, _ = _recovered(tmp_path, capsys, tmp_path / "head" / "x.mcap", "rec-head")
    rigs = len([t for t in original if t.startswith("/rig/")])
    assert head["messages"] + 100 - rigs < n <= head["messages"] + 100 and n % rigs == 0, (n, head["messages"])


def test_a_chunk_failing_its_crc_stops_the_recovery(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    original: dict[str, list[tuple[int, bytes]]]) -> None:
    """The chunks' CRCs are checked: a second chunk whose records do not give its CRC ends the recovery before it
    (the first chunk's whole samples only), and replay / bag reading say the file is damaged. Before, the
    recovery did not check CRCs and copied the changed messages."""
    import struct

    f, _ = copy_bag(bundled_bags_dir() / BAG, tmp_path / "crc")
    whole, line, got = _recovered(tmp_path, capsys, f, "whole")
    assert whole["stopped"] is None and got == original  # the copy itself is whole, its CRCs right
    data = bytearray(f.read_bytes())
    ch = [a for a, _ in mcap_chunk_spans(data)]
    assert len(ch) >= 2
    crc_at = ch[1] + 9 + 24
    struct.pack_into("<I", data, crc_at, struct.unpack_from("<I", data, crc_at)[0] ^ 1)
    f.write_bytes(bytes(data))
    assert main(["replay", str(f.parent), "--out", str(tmp_path / "o"), "--no-rrd", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "checksum" in err and "damaged" in err and "orbiter recover" in err, err
    rep, line, got = _recovered(tmp_path, capsys, f, "rec")
    assert "CRCValidationError" in line
    assert "CRCValidationError" in str(rep["stopped"]) and rep["bytes_read"] == ch[1], rep
    assert rep["damaged_chunk_at"] == ch[1] and rep["damaged_chunk_kept"] == 0, rep
    assert "none of its messages is read" in line, line
    n = _prefix_of(got, original)
    assert 0 < n < sum(len(v) for v in original.values())
    # the first chunk's messages, less an incomplete last sample: read back from the first chunk alone
    first = bytes(data[:ch[1]])
    (tmp_path / "head").mkdir()
    (tmp_path / "head" / "x.mcap").write_bytes(first)
    head, _, _ = _recovered(tmp_path, capsys, tmp_path / "head" / "x.mcap", "rec-head")
    assert head["messages"] == n
