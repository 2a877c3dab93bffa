"""Rig bags: write → read back with rosbags' AnyReader (an independent decoder), both storage formats,
determinism, the contract checks, bag-info on good and bad bags, the streaming reader."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from orbiter_ros import contract
from orbiter_ros.adapters.bag import BagWriter, RigBagStream, iter_samples, read_all, typestore
from orbiter_ros.cli import main
from orbiter_ros.errors import InputDataError
from orbiter_ros.model.geometry import geometry_of

N = 1500  # samples (> one writer block of the reader's chunking below)


def _data(design, seed=0):
    rng = np.random.default_rng(seed)
    st = contract.SYNTHETIC_EPOCH_NS + np.round(np.arange(N) * contract.SAMPLE_PERIOD_NS).astype(np.int64)
    crank = np.mod(np.arange(N) * np.radians(20.0), 2 * np.pi)[:, None]  # 60 Hz at 1080 Hz: the speed below
    omega = np.full((N, 1), 2 * np.pi * 60)
    pr = rng.uniform(0.9e6, 3.5e6, (N, len(contract.pressure_channels(design))))
    pb = rng.normal(0.0, 1e-5, (N, len(contract.probe_channels(design))))
    return st, crank, omega, pr, pb


def _write(path: Path, design, storage="mcap", seed=0, drop=None, stamps=None):
    st, crank, omega, pr, pb = _data(design, seed)
    log = st  # log (receive) times stay increasing; header stamps as given
    if stamps is not None:
        st = stamps
    specs = {s.name: s for s in contract.rig_topics(design)}
    with BagWriter(path, storage, custom_data={"synthetic": "true"}) as w:
        hs, pos, vel = [], [], []
        for topic, p, v in ((contract.CRANK_TOPIC, crank, omega), (contract.PRESSURES_TOPIC, pr, None),
                            (contract.PROBES_TOPIC, pb, None)):
            if topic == drop:
                continue
            s = specs[topic]
            hs.append(w.add_joint_state_topic(topic, s.frame_id, s.channels, with_velocity=v is not None))
            pos.append(p)
            vel.append(v)
        w.write_interleaved(hs, st, pos, vel, log_time_ns=log)
    return st, crank, omega, pr, pb


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(path.iterdir()):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_anyreader(tmp_path, reference_design, storage):
    """Every topic, type, count, stamp, frame, name and value as written, read by rosbags' AnyReader."""
    st, crank, omega, pr, pb = _write(tmp_path / "b", reference_design, storage)
    expect = {contract.CRANK_TOPIC: (crank, omega, "crank_case", contract.CRANK_TOPIC),
              contract.PRESSURES_TOPIC: (pr, None, "fixed_scroll", None),
              contract.PROBES_TOPIC: (pb, None, "crank_case", None)}
    names = {s.name: s.channels for s in contract.rig_topics(reference_design)}
    seen = {t: 0 for t in expect}
    with AnyReader([tmp_path / "b"], default_typestore=typestore()) as r:
        assert {c.topic: c.msgtype for c in r.connections} == dict.fromkeys(expect, contract.JOINT_STATE)
        for con, t, raw in r.messages():
            m = r.deserialize(raw, con.msgtype)
            i = seen[con.topic]
            pos, vel, frame, _ = expect[con.topic]
            assert t == st[i]  # log time = acquisition time
            assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == st[i]
            assert m.header.frame_id == frame
            assert tuple(m.name) == names[con.topic]
            np.testing.assert_array_equal(m.position, pos[i])
            if vel is None:
                assert len(m.velocity) == 0
            else:
                np.testing.assert_array_equal(m.velocity, vel[i])
            assert len(m.effort) == 0
            seen[con.topic] += 1
    assert seen == dict.fromkeys(expect, N)
    assert (tmp_path / "b" / "metadata.yaml").exists()


def test_template_bytes_equal_typestore_serialisation(tmp_path, reference_design):
    """The writer's template CDR equals rosbags' own serialize_cdr of the same message."""
    ts = typestore()
    js, hdr, tm = (ts.types[n] for n in ("sensor_msgs/msg/JointState", "std_msgs/msg/Header",
                                         "builtin_interfaces/msg/Time"))
    st, _crank, _omega, pr, _pb = _write(tmp_path / "b", reference_design)
    names = contract.pressure_channels(reference_design)
    with AnyReader([tmp_path / "b"]) as r:
        con = next(c for c in r.connections if c.topic == contract.PRESSURES_TOPIC)
        _, _, raw = next(iter(r.messages(connections=[con])))
    sec, ns = divmod(int(st[0]), 1_000_000_000)
    m = js(header=hdr(stamp=tm(sec=sec, nanosec=ns), frame_id="fixed_scroll"), name=list(names),
           position=pr[0], velocity=np.zeros(0), effort=np.zeros(0))
    assert bytes(ts.serialize_cdr(m, js.__msgtype__)) == bytes(raw)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_same_input_same_bytes(tmp_path, reference_design, storage):
    """Same data -> identical bytes (the storage file embeds its own name: same bag name, two parents)."""
    _write(tmp_path / "a" / "bag", reference_design, storage)
    _write(tmp_path / "b" / "bag", reference_design, storage)
    assert _digest(tmp_path / "a" / "bag") == _digest(tmp_path / "b" / "bag")
    _write(tmp_path / "c" / "bag", reference_design, storage, seed=1)
    assert _digest(tmp_path / "a" / "bag") != _digest(tmp_path / "c" / "bag")


def test_rig_sim_twice_same_seed_identical(tmp_path):
    """`orbiter rig-sim` twice with the same seed: byte-identical bag and sidecar."""
    outs = []
    for k in range(2):
        d = tmp_path / f"run{k}"
        d.mkdir()
        assert main(["rig-sim", "--scenario", "steady-high-load-a", "--duration", "0.05", "--seed", "3",
                     "--out", str(d / "bag")]) == 0
        outs.append(d / "bag")
    assert _digest(outs[0]) == _digest(outs[1])
    assert (outs[0].parent / "bag.json").read_bytes() == (outs[1].parent / "bag.json").read_bytes()
    # a different seed changes the noise (so the comparison above can fail)
    main(["rig-sim", "--scenario", "steady-high-load-a", "--duration", "0.05", "--seed", "4",
          "--out", str(tmp_path / "other")])
    a = read_all(outs[0]).position[contract.PRESSURES_TOPIC]
    b = read_all(tmp_path / "other").position[contract.PRESSURES_TOPIC]
    assert not np.array_equal(a, b)


def test_streaming_reader_groups_by_stamp(tmp_path, reference_design):
    st, crank, omega, pr, pb = _write(tmp_path / "b", reference_design)
    chunks = list(iter_samples(tmp_path / "b", chunk_samples=256))
    assert len(chunks) >= N // 256
    assert all(len(c) <= 256 for c in chunks)
    assert [c.index0 for c in chunks] == list(np.cumsum([0] + [len(c) for c in chunks[:-1]]))
    allc = read_all(tmp_path / "b", chunk_samples=256)
    np.testing.assert_array_equal(allc.stamp_ns, st)
    np.testing.assert_array_equal(allc.crank_rad, crank[:, 0])
    np.testing.assert_array_equal(allc.omega_rad_s, omega[:, 0])
    np.testing.assert_array_equal(allc.position[contract.PRESSURES_TOPIC], pr)
    np.testing.assert_array_equal(allc.position[contract.PROBES_TOPIC], pb)
    # channel selection/reordering by name
    want = ("discharge", "t2")
    sel = read_all(tmp_path / "b", channels={contract.PRESSURES_TOPIC: want})
    names = contract.pressure_channels(reference_design)
    np.testing.assert_array_equal(sel.position[contract.PRESSURES_TOPIC], pr[:, [names.index(w) for w in want]])
    # RigChunk view
    rs = RigBagStream(tmp_path / "b", chunk_samples=500)
    rcs = list(rs)
    assert rs.t0_ns == st[0]
    np.testing.assert_array_equal(np.concatenate([c.stamp_ns for c in rcs]), st)
    np.testing.assert_allclose(np.concatenate([c.t_s for c in rcs]), (st - st[0]) * 1e-9, rtol=0, atol=1e-12)
    assert rcs[0].pressure_names == names and rcs[0].probe_names == contract.probe_channels(reference_design)


def test_reader_errors(tmp_path, reference_design):
    st = contract.SYNTHETIC_EPOCH_NS + np.arange(N, dtype=np.int64) * 462963
    bad = st.copy()
    bad[700] = bad[699]
    _write(tmp_path / "rep", reference_design, stamps=bad)
    with pytest.raises(InputDataError, match=r"sample 700: repeated header stamp"):
        read_all(tmp_path / "rep")
    _write(tmp_path / "nop", reference_design, drop=contract.PRESSURES_TOPIC)
    with pytest.raises(InputDataError, match=r"missing topic /rig/pressures"):
        list(RigBagStream(tmp_path / "nop"))
    with pytest.raises(InputDataError, match=r"no such bag"):
        read_all(tmp_path / "nothing")


def test_contract_checks(reference_design):
    specs = contract.rig_topics(reference_design, geometry_of(reference_design).names)
    ok_types = {s.name: s.msgtype for s in specs if s.required}
    ok_ch = {s.name: s.channels for s in specs if s.required}
    assert contract.check_topics(ok_types, ok_ch, specs) == []
    v = contract.check_topics({**ok_types, contract.PROBES_TOPIC: "std_msgs/msg/Float64MultiArray"}, ok_ch, specs)
    assert [x.topic for x in v] == [contract.PROBES_TOPIC] and "wrong type" in v[0].reason
    t = dict(ok_types)
    del t[contract.CRANK_TOPIC]
    assert any("missing required topic" in x.reason for x in contract.check_topics(t, ok_ch, specs))
    ch = {**ok_ch, contract.PRESSURES_TOPIC: (*ok_ch[contract.PRESSURES_TOPIC][1:], "t9")}
    reasons = " ".join(x.reason for x in contract.check_topics(ok_types, ch, specs))
    assert "missing channel(s) t1" in reasons and "unknown channel(s) t9" in reasons
    table = contract.contract_table_markdown(reference_design)
    for s in specs:
        assert f"`{s.name}`" in table


def test_bag_info_ok_and_violations(tmp_path, reference_design, capsys):
    _write(tmp_path / "good", reference_design)
    assert main(["bag-info", str(tmp_path / "good")]) == 0
    out = capsys.readouterr().out
    assert "contract: OK" in out and "[SYNTHETIC" in out and f"{contract.SAMPLE_RATE_HZ:.2f}" in out
    # out-of-order stamps
    st = contract.SYNTHETIC_EPOCH_NS + np.arange(N, dtype=np.int64) * 462963
    st[10], st[11] = st[11], st[10]
    _write(tmp_path / "ooo", reference_design, stamps=st)
    assert main(["bag-info", str(tmp_path / "ooo")]) == 2
    cap = capsys.readouterr()
    assert "out-of-order" in cap.out and "sample 11" in cap.out and "Traceback" not in cap.err
    # a missing topic
    _write(tmp_path / "noprobe", reference_design, drop=contract.PROBES_TOPIC)
    assert main(["bag-info", str(tmp_path / "noprobe")]) == 2
    assert "missing required topic" in capsys.readouterr().out


def test_bag_info_corrupt_and_truncated(tmp_path, reference_design, capsys):
    _write(tmp_path / "t", reference_design)
    f = next((tmp_path / "t").glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])  # truncated: no summary, footer or magic at the end
    rc = main(["bag-info", str(tmp_path / "t")])
    cap = capsys.readouterr()
    assert rc == 2 and "cannot read bag" in cap.err and "Traceback" not in cap.err
    shutil.rmtree(tmp_path / "t")
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping\n")
    assert main(["bag-info", str(tmp_path / "t")]) == 2
    assert "cannot read bag" in capsys.readouterr().err


def test_bag_info_ranges_and_shaft_speed(capsys):
    """bag-info's channel ranges and shaft speed (first, last, largest, when 95 % of it is first reached) are those
    of the bag's messages read back with rosbags; the start-up bag is said to be one, a steady one not."""
    import json
    import math

    from rosbags.typesys import Stores, get_typestore

    from orbiter_ros.cli._common import bundled_bags_dir

    ts = get_typestore(Stores.ROS2_JAZZY)
    for name, startup in (("startup", True), ("steady-high-load-a", False)):
        bag = bundled_bags_dir() / name
        assert main(["bag-info", str(bag), "--json"]) == 0
        rep = json.loads(capsys.readouterr().out)
        vals: dict[str, list] = {}
        with AnyReader([bag]) as r:
            for c, _t, raw in r.messages():
                m = ts.deserialize_cdr(raw, c.msgtype)
                vals.setdefault(c.topic, []).append(
                    (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, list(m.name), np.asarray(m.position),
                     np.asarray(m.velocity)))
        for topic in (contract.PRESSURES_TOPIC, contract.PROBES_TOPIC):
            pos = np.array([v[2] for v in vals[topic]])
            for j, ch in enumerate(vals[topic][0][1]):
                assert rep["ranges"][topic][ch] == [pos[:, j].min(), pos[:, j].max()], (name, topic, ch)
        st = np.array([v[0] for v in vals[contract.CRANK_TOPIC]])
        om = np.array([v[3][0] for v in vals[contract.CRANK_TOPIC]]) / (2 * math.pi)
        sp = rep["shaft_speed"]
        assert (sp["first_hz"], sp["last_hz"], sp["max_hz"]) == pytest.approx((om[0], om[-1], om.max()), rel=1e-12)
        i = int(np.flatnonzero(om >= 0.95 * om.max())[0])
        assert sp["t_95_s"] == pytest.approx((st[i] - rep["start_ns"]) * 1e-9, abs=1e-9)
        assert sp["startup"] is startup
        assert main(["bag-info", str(bag)]) == 0
        out = capsys.readouterr().out
        assert ("(a start-up)" in out) is startup and f"{contract.PRESSURES_TOPIC} range [bar abs]: " in out
