"""Rerun recording of a replay or a live run: columnar logging of the pipeline's chunks.

An adapter (no physics): :class:`RerunLogger` turns the chunks of :mod:`orbiter_ros.records` into
a Rerun recording (``.rrd`` file and/or a live viewer), laid out by
:func:`orbiter_ros.adapters.blueprint.make_blueprint`. The per-sample signals of a chunk are sent
columnar, all entities in one Arrow record batch (``rr.send_record_batch``; no per-sample ``rr.log``);
contact-state changes (per family), revolution strips and events in a record batch each.

Timelines
---------
- ``time`` (timestamp): the acquisition stamp ``stamp_ns`` of each sample (the bag's header stamps).
- ``crank`` (sequence): the *unwrapped* crank angle in whole degrees since the start of the run's
  first revolution (revolution ``n`` spans ``[360 n, 360 (n+1))``). A sequence of degrees, not of
  sample index, because the paper's figures and an engineer's questions are "vs crank angle": the
  time-series x axis then reads directly in crank degrees, a window of 720 on it is two
  revolutions whatever the shaft speed, and a start-up ramp is not stretched by its slow first
  turns. 1° resolution suffices: the rig samples every 20° at 60 Hz; at lower speeds several
  samples share a degree and are all kept (rows at the same index).

Entities (stable; the unit in each name)
----------------------------------------
Scalars entities with several series hold one *instance* per series, in a fixed order, named
in the legend by a static ``SeriesLines`` (one row per sample instead of one per series: the
logging cost is per row). :func:`entity_paths` lists them. The recording is for looking at, so
its small quantities are in display units (µm, mrad, bar: a Rerun plot does not scale its axis,
and in SI its ticks read ``0.000 001``); the results bag and ``summary.json`` are in SI.

- ``model/wobble/{tilt_mrad,z_o_um,theta_x_mrad,theta_y_mrad}``: model tilt magnitude, axial
  displacement and tilts (one series each).
- ``measured/wobble/{tilt_mrad,z_o_um,theta_x_mrad,theta_y_mrad}``: the same from the proximity
  probes (only when they are recorded); ``error/q``: model − measured, instances
  ``(z_o_um, theta_x_mrad, theta_y_mrad)``; ``measured/probes_um``: raw probe displacements (µm),
  one instance per probe channel.
- ``model/tilt_trajectory``: LineStrips2D of ``(θx, −θy)`` in **mrad** over the last full
  revolution, logged when a revolution completes (``−θy`` because Rerun's 2D view draws +y
  downwards: on screen +θy points up); ``model/tilt_trajectory/current``: Points2D, the current
  ``(θx, −θy)`` (mrad) every sample; ``measured/tilt_trajectory[/current]``: from the probes.
- ``contact/force``: resultant normal force (N), one instance per family in ``FAMILIES`` order;
  ``contact/min_gap_um``: smallest gap (µm), same instances; ``contact/events``: TextLog, one line
  per finished contact episode, at its release.
- ``loads/{Fz_N,Mx_Nm,My_Nm}``: the forcing functions about ``O_o``; ``loads/in_plane``:
  instances ``(Fx_N, Fy_N, Mz_Nm, Fr_N, Ft_N)``.
- ``pressures_bar``: rig pressure channels (bar abs), one instance per channel (``RigChunk.pressure_names``).
- ``scene/fixed_scroll``: LineStrips3D (static), the fixed wrap in the fixed frame (m);
  ``scene/fixed_contacts/tip``: the fixed wrap's tip contact points (static positions).
- ``scene/orbiting_scroll``: LineStrips3D (static, orbiter frame) + a Transform3D per sample:
  orbit translation ``c(θ)`` true to scale, ``z_o`` and the tilts multiplied by ``exaggeration``;
  ``scene/orbiting_scroll/contacts/<family>``: the family's contact points (static positions,
  orbiter frame), recoloured/enlarged while the family is in contact (rows only at changes).
- ``scene/scale``: TextDocument stating the exaggeration factor.
- ``model/orders/{z_o_um,tilt_mrad}``, ``measured/orders/...``: BarChart, the wobble by crank order (as
  ``orders.png`` and ``summary.json``'s ``orders``): the amplitude of ``z_o`` (µm) and the largest tilt of each order
  (the semi-major axis of its tilt ellipse, mrad; :func:`orbiter_ros.model.wobble.tilt_ellipse_semi_major`) at
  orders ``1..K``, the synchronous average of the last ``ORDER_REVOLUTIONS`` (50) whole revolutions, one row per
  revolution at the sample that completed it (scrubbing the time shows how the orders settle); ``K`` is half the
  samples in a revolution (its Nyquist order), at most ``ORDER_MAX`` (12). The bars' abscissa is the order, the
  model's drawn just left of it and the probes' just right.

The flank families (λ2–5) have no fixed points on the wraps (the contact lines move with the
orbit), so they are not drawn in 3D; their forces are under ``contact/force``.

Geometry conventions (docs/model.md): the orbiting wrap is the fixed one rotated by π about the
origin, translated by the orbit centre ``c = r_o (cos ψ, sin ψ)`` with ``ψ = φ_ie − π/2 − θ``.
A body point moves by the small rotation ``(θx, θy, 0) × r`` plus ``z_o`` along z.
"""

from __future__ import annotations

import functools
import math
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.errors import InputDataError, OrbiterError
from orbiter_ros.model.design import Design
from orbiter_ros.model.geometry import orbit_centre_m
from orbiter_ros.model.wobble import OrderAnalyzer, running_average, tilt_ellipse_semi_major
from orbiter_ros.paths import check_output_file
from orbiter_ros.records import (
    FAMILIES,
    LOAD_COLUMNS,
    ContactEvent,
    LoadChunk,
    MonitorChunk,
    RigChunk,
    StateChunk,
    concat_chunks,
)
from orbiter_ros.report import ORDER_MAX, ORDER_REVOLUTIONS, CrankCounter, orders_shown

F64 = NDArray[np.float64]
TWO_PI = 2.0 * math.pi
COORD_ENTITIES = ("z_o_um", "theta_x_mrad", "theta_y_mrad")
"""The recording's wobble series (``model/wobble/...``, ``measured/wobble/...``, the instances of ``error/q``): the
state ``q = (z_o, θx, θy)`` in display units, µm and mrad (:data:`COORD_SCALE` times the SI values; the results
bag and ``summary.json`` stay in SI). Rerun's plots do not scale an axis: in metres and radians their ticks read
``0.000 001`` and ``0.0002``."""
UM_PER_M = 1e6
MRAD_PER_RAD = 1e3
BAR_PER_PA = 1e-5
COORD_SCALE = (UM_PER_M, MRAD_PER_RAD, MRAD_PER_RAD)
"""Display unit per SI unit of :data:`COORD_ENTITIES`: µm per m, mrad per rad."""
TILT_ENTITY = "tilt_mrad"
"""The tilt magnitude ``|θ|`` series under ``model/wobble`` and ``measured/wobble``, in mrad (as the 2D trajectory)."""
GAP_ENTITY = "contact/min_gap_um"
"""Smallest gap per contact family, µm."""
PRESSURE_ENTITY = "pressures_bar"
"""The rig's pressure channels, bar (absolute; 1 bar = 1e5 Pa)."""
PROBE_ENTITY = "measured/probes_um"
"""The proximity probes' readings, µm."""
ORDER_ENTITIES = ("z_o_um", "tilt_mrad")
"""The bar charts under ``model/orders`` and ``measured/orders``: each crank order's ``z_o`` amplitude (µm) and largest
tilt (mrad)."""
ORDER_BAR_WIDTH = 0.4
"""Width of an order's bar (in orders): the model's bar is centred at ``k − 0.2``, the probes' at ``k + 0.2``."""
_ORDER_SHIFT = {"model": -0.5 * ORDER_BAR_WIDTH, "measured": 0.5 * ORDER_BAR_WIDTH}
ORDERS_EVERY_SAMPLES = 1080
"""The crank-order bars are sent to Rerun once this many samples have passed (1 s of the rig's 1080 Hz data; a row
per revolution either way): a send costs ~2 ms whatever its rows."""
_MAIN_LOADS = [LOAD_COLUMNS.index(c) for c in ("Fz_N", "Mx_Nm", "My_Nm")]
_IN_PLANE_LOADS = [k for k in range(len(LOAD_COLUMNS)) if k not in _MAIN_LOADS]

#: colour (RGB) of each contact family in plots and in the 3D view
FAMILY_COLORS: dict[str, tuple[int, int, int]] = {
    "tip": (230, 25, 75), "flank_2": (245, 130, 48), "flank_3": (255, 225, 25), "flank_4": (210, 245, 60),
    "flank_5": (60, 180, 75), "thrust": (0, 130, 200), "crank_case": (145, 30, 180), "hub": (240, 50, 230),
}
MODEL_COLOR = (31, 119, 180)
MEASURED_COLOR = (214, 39, 40)
INACTIVE_COLOR = (110, 110, 110)


def tilt_quaternions(theta_x_rad: F64, theta_y_rad: F64, factor: float = 1.0) -> F64:
    """Quaternions ``(x, y, z, w)`` of the rotation vector ``factor · (θx, θy, 0)`` (N×4).

    The small-angle kinematics (paper eq. 2) move a body point ``r`` by ``(θx, θy, 0) × r``.
    """
    vx = factor * np.asarray(theta_x_rad, dtype=np.float64)
    vy = factor * np.asarray(theta_y_rad, dtype=np.float64)
    a = np.hypot(vx, vy)
    s = 0.5 * np.sinc(a / TWO_PI)  # sin(a/2)/a, finite at a = 0
    return np.column_stack([vx * s, vy * s, np.zeros_like(a), np.cos(a / 2)])


def _wrap_strips(design: Design, z_bottom_m: float, z_top_m: float, sign: float, n: int = 600) -> list[F64]:
    """Wrap outline at two heights plus vertical edges (3D polylines, m); ``sign = −1`` rotates by π."""
    from orbiter_ros.model.involute import wrap_outline_xy

    w = design.wrap
    xy = sign * wrap_outline_xy(w.r_b_m, w.phi_i0_rad, w.phi_is_rad, w.phi_ie_rad, w.phi_o0_rad, w.phi_os_rad, n)
    xy = np.vstack([xy, xy[:1]])
    strips = [np.column_stack([xy, np.full(len(xy), z)]) for z in (z_bottom_m, z_top_m)]
    for i in np.linspace(0, len(xy) - 2, 16).astype(int):
        strips.append(np.array([[xy[i, 0], xy[i, 1], z_bottom_m], [xy[i, 0], xy[i, 1], z_top_m]]))
    return strips


def _circle(r_m: float, z_m: float, n: int = 120) -> F64:
    a = np.linspace(0, TWO_PI, n + 1)
    return np.column_stack([r_m * np.cos(a), r_m * np.sin(a), np.full(n + 1, z_m)])


def _makeup(rig: RigChunk | None, loads: LoadChunk | None, monitor: MonitorChunk) -> tuple[bool, ...]:
    """Which optional parts a chunk has (chunks are gathered into one only when these agree)."""
    return (rig is None, rig is None or rig.probes_m is None, loads is None, monitor.measured_q is None,
            monitor.error_q is None)


def _take(chunk: Any, sel: NDArray[np.intp]) -> Any:
    """Rows ``sel`` of a record chunk (every per-sample array field; others kept)."""
    if chunk is None:
        return None
    n = len(chunk)
    kw = {}
    for k, v in vars(chunk).items():
        kw[k] = v[sel] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n else v
    return type(chunk)(**kw)


class _Columns:
    """The per-sample component columns of one logged chunk, for many entities, sent as ONE Arrow record batch.

    ``rr.send_record_batch`` (Rerun splits it into a chunk per entity, exactly what ``rr.send_columns`` per
    entity would log) instead of a ``send_columns`` call per entity: on the bundled bag ~150 µs of Python and
    ~250 µs of Rerun's encoder per call, about 25 calls per chunk. Every column is built directly as Arrow with
    Rerun's own descriptor and type (:func:`_component`): Scalars as ``list<float64>`` (one row per sample, one
    value per instance), the others one instance per row (:meth:`one_per_row`; ``rr.<Archetype>.columns`` costs
    ~0.2 ms a call). Timelines ``time`` (timestamp, ns) and ``crank`` (sequence).
    """

    def __init__(self, stamp_ns: NDArray[np.int64], crank_deg: NDArray[np.int64]) -> None:
        import pyarrow as pa

        self.n = len(stamp_ns)
        self.fields = [pa.field("time", pa.timestamp("ns")), pa.field("crank", pa.int64())]
        self.arrays = [pa.array(np.asarray(stamp_ns, dtype=np.int64).astype("datetime64[ns]")),
                       pa.array(np.asarray(crank_deg, dtype=np.int64))]

    def _field(self, path: str, archetype: str, component: str, component_type: str, arr: Any) -> None:
        import pyarrow as pa

        meta = {"rerun:entity_path": "/" + path.lstrip("/"), "rerun:archetype": archetype,
                "rerun:component": component, "rerun:component_type": component_type, "rerun:kind": "data"}
        self.fields.append(pa.field(f"{path}:{component}", arr.type, metadata=meta))
        self.arrays.append(arr)

    def scalars(self, path: str, values: F64) -> None:
        """A Scalars entity: ``values`` ``(N,)`` (one series) or ``(N, k)`` (k instances)."""
        import pyarrow as pa

        v = np.ascontiguousarray(values, dtype=np.float64)
        k = 1 if v.ndim == 1 else int(v.shape[1])
        off = pa.array(np.arange(0, self.n * k + 1, k, dtype=np.int32))
        desc, _ = _component("Scalars:scalars")
        self._field(path, *desc, pa.ListArray.from_arrays(off, pa.array(v.reshape(-1))))

    def one_per_row(self, path: str, component: str, values: Any) -> None:
        """One instance per row of Rerun's ``component`` (e.g. ``"Points2D:positions"``), built as Arrow directly
        with Rerun's own descriptor and types (what ``rr.<Archetype>.columns`` builds, without its per-call cost):
        ``values`` ``(N,)`` for a primitive item (radius, colour as packed RGBA ``uint32``, text) or ``(N, d)`` for
        a fixed-size vector (positions, translations, quaternions; stored as float32, as Rerun does)."""
        import pyarrow as pa

        desc, list_type = _component(component)
        item = list_type.value_type
        if pa.types.is_fixed_size_list(item):
            flat = np.ascontiguousarray(values, dtype=item.value_type.to_pandas_dtype()).reshape(-1)
            inner = pa.FixedSizeListArray.from_arrays(pa.array(flat), type=item)
        elif pa.types.is_string(item):
            inner = pa.array(values, type=item)
        else:
            inner = pa.array(np.ascontiguousarray(values, dtype=item.to_pandas_dtype()))
        off = pa.array(np.arange(self.n + 1, dtype=np.int32))
        self._field(path, *desc, pa.ListArray.from_arrays(off, inner, type=list_type))

    def send(self, rec: Any) -> None:
        import pyarrow as pa
        import rerun as rr

        if len(self.arrays) > 2:
            rr.send_record_batch(pa.RecordBatch.from_arrays(self.arrays, schema=pa.schema(self.fields)),
                                 recording=rec, index=["time", "crank"])


def _strips_rows(strips: Sequence[F64]) -> Any:
    """``LineStrips2D:strips`` as Arrow, one strip per row: ``list<list<fixed_size_list<float32, 2>>>``."""
    import pyarrow as pa

    point = pa.list_(pa.field("item", pa.float32(), nullable=False), 2)
    strip = pa.list_(pa.field("item", point, nullable=False))
    xy = np.ascontiguousarray(np.concatenate(strips), dtype=np.float32).reshape(-1)
    ends = np.cumsum([len(s) for s in strips])
    pts = pa.FixedSizeListArray.from_arrays(pa.array(xy), type=point)
    inner = pa.ListArray.from_arrays(pa.array(np.concatenate([[0], ends]).astype(np.int32)), pts, type=strip)
    return pa.ListArray.from_arrays(pa.array(np.arange(len(strips) + 1, dtype=np.int32)), inner,
                                    type=pa.list_(pa.field("item", strip, nullable=True)))


@functools.cache
def _tensor_type() -> tuple[Any, Any, int, int, list[Any]]:
    """Rerun's ``TensorData`` column: ``(its list type, the buffer's dense union, the union's float64 type code and
    child index, the union's children, empty)``."""
    import pyarrow as pa

    _, list_type = _component("BarChart:values")
    union = list_type.value_type.field("buffer").type
    j = [f.name for f in union].index("F64")
    return list_type, union, union.type_codes[j], j, [pa.nulls(0, f.type) for f in union]


def _tensor_rows(flat: F64, lens: NDArray[np.int64]) -> Any:
    """1D float64 ``TensorData`` (``BarChart:values`` / ``abscissa``) as Arrow, one tensor per row, row ``i`` the next
    ``lens[i]`` values of ``flat``: Rerun's own type (a struct of shape, names and a dense union of buffers; what
    ``rr.BarChart`` builds at ~1 ms a call)."""
    import pyarrow as pa

    list_type, union, code, j, empty = _tensor_type()
    st = list_type.value_type
    n = len(lens)
    rows = pa.array(np.arange(n + 1, dtype=np.int32))
    shape = pa.ListArray.from_arrays(rows, pa.array(np.asarray(lens, dtype=np.uint64)), type=st.field("shape").type)
    off = pa.array(np.concatenate([[0], np.cumsum(lens)]).astype(np.int32))
    children = list(empty)
    children[j] = pa.ListArray.from_arrays(off, pa.array(np.asarray(flat, dtype=np.float64)), type=union[j].type)
    buf = pa.Array.from_buffers(union, n, [None, pa.py_buffer(np.full(n, code, dtype=np.int8)),
                                           pa.py_buffer(np.arange(n, dtype=np.int32))], children=children)
    struct = pa.StructArray.from_arrays([shape, pa.nulls(n, st.field("names").type), buf], fields=list(st))
    return pa.ListArray.from_arrays(rows, struct, type=list_type)


def _uint32_rows(values: NDArray[np.uint32], component: str) -> Any:
    """A uint32 component with one instance per row (e.g. ``BarChart:color``) as Arrow."""
    import pyarrow as pa

    _, list_type = _component(component)
    return pa.ListArray.from_arrays(pa.array(np.arange(len(values) + 1, dtype=np.int32)), pa.array(values),
                                    type=list_type)


def _float_rows(flat: F64, lens: NDArray[np.int64], component: str) -> Any:
    """A float32 list component (e.g. ``BarChart:widths``) as Arrow, row ``i`` the next ``lens[i]`` values."""
    import pyarrow as pa

    _, list_type = _component(component)
    off = pa.array(np.concatenate([[0], np.cumsum(lens)]).astype(np.int32))
    return pa.ListArray.from_arrays(off, pa.array(np.asarray(flat, dtype=np.float32)), type=list_type)


_COMPONENT_SAMPLES: dict[str, dict[str, Any]] = {
    "BarChart": {"values": np.arange(2.0), "abscissa": np.arange(2.0), "widths": [0.4, 0.4], "color": [(0, 0, 0)]},
    "Scalars": {"scalars": [0.0]},
    "LineStrips2D": {"strips": [[[0.0, 0.0], [1.0, 1.0]]]},
    "Points2D": {"positions": [[0.0, 0.0]]},
    "Points3D": {"colors": np.zeros((1, 4), dtype=np.uint8), "radii": [1.0]},
    "Transform3D": {"translation": [[0.0, 0.0, 0.0]], "quaternion": [[0.0, 0.0, 0.0, 1.0]]},
    "TextLog": {"text": ["a"], "level": ["INFO"]},
}


@functools.cache
def _component(component: str) -> tuple[tuple[str, str, str], Any]:
    """``((archetype, component, component type), Arrow list type)`` of Rerun's column for ``component``
    (``"Archetype:field"``), taken from Rerun itself (``rr.<Archetype>.columns`` on a sample)."""
    import rerun as rr

    archetype = component.split(":", 1)[0]
    for c in getattr(rr, archetype).columns(**_COMPONENT_SAMPLES[archetype]):
        d = c.component_descriptor()
        if d.component == component:
            return (d.archetype or "", d.component, d.component_type or ""), c.as_arrow_array().type
    raise KeyError(component)


def _rgba_u32(rgb: NDArray[np.integer]) -> NDArray[np.uint32]:
    """Rerun's packed colour ``0xRRGGBBAA`` of opaque RGB rows ``(N, 3)``."""
    c = np.asarray(rgb, dtype=np.uint32)
    return ((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(0xFF)).astype(np.uint32)


_FAMILY_RGBA = _rgba_u32(np.array([FAMILY_COLORS[f] for f in FAMILIES]))
_INACTIVE_RGBA = _rgba_u32(np.array([INACTIVE_COLOR]))[0]
_ORDER_RGBA = {"model": _rgba_u32(np.array([MODEL_COLOR]))[0], "measured": _rgba_u32(np.array([MEASURED_COLOR]))[0]}


class RerunLogger:
    """Logs a run to Rerun: static scene, per-chunk signals (columnar), contact events.

    ``exaggeration``: factor applied to ``z_o`` and the tilts in the 3D view (shown in the view's
    name and in ``scene/scale``); ``flush_every_s``: wall-clock interval of the periodic flush to
    the sinks (so an interrupted run leaves a readable ``.rrd``); ``write_footer``: write the
    ``.rrd`` footer (chunk manifest, kept in memory: about 100 bytes per chunk) on close;
    ``decimate``: log every ``decimate``-th sample of the per-sample signals (run-wide sample
    index ``% decimate == 0``; contact-state changes and events are always logged exactly);
    ``batch_samples``: gather chunks until they hold this many samples and log them as one (Rerun's cost
    is mostly per call, about 12 per logged chunk: the offline replay's small pipeline chunks are logged
    in batches; :meth:`flush`, :meth:`close` and :meth:`log_events` log what is gathered); ``orders_every``: the
    crank-order bar charts (a row per revolution either way) are sent once this many samples have passed (~2 ms a
    send, whatever its rows: a node logging every 54 samples would spend ~35 µs per sample on them).
    Usage::

        log = RerunLogger(design, recording_id="run-1")
        log.start(Path("out/recording.rrd"), spawn=False)
        log.log_static(pressure_names, probe_names)
        for rig, loads, state, monitor in pipeline:  # chunks of the same samples
            log.log_chunk(rig, loads, state, monitor)  # also logs monitor.events
        log.close()
    """

    def __init__(self, design: Design, *, recording_id: str | None = None, application_id: str = "orbiter_ros",
                 exaggeration: float = 500.0, flush_every_s: float = 2.0, write_footer: bool = True,
                 decimate: int = 1, batch_samples: int = 1, orders_every: int = ORDERS_EVERY_SAMPLES) -> None:
        import rerun as rr

        if not exaggeration > 0:
            raise ValueError("exaggeration must be > 0")
        if decimate < 1:
            raise ValueError("decimate must be >= 1")
        self.decimate = int(decimate)
        self.design = design
        self.exaggeration = float(exaggeration)
        self.flush_every_s = flush_every_s
        self.write_footer = write_footer
        self.recording_id = recording_id or uuid.uuid4().hex
        self.application_id = application_id
        self.rec = rr.RecordingStream(application_id, recording_id=self.recording_id)
        self._crank = CrankCounter()
        self._rev_done: int | None = None
        self._traj: dict[str, tuple[F64, F64]] = {}
        self._orders: dict[str, OrderAnalyzer] = {}
        self._active: NDArray[np.bool_] = np.zeros(len(FAMILIES), dtype=bool)
        self._active_known = False
        self._last_flush = time.monotonic()
        self._instance_names: dict[str, tuple[str, ...]] = {}
        self._recent: tuple[F64, NDArray[np.int64], F64] | None = None  # (t_s, stamp_ns, cum_rad) of the last chunk
        self._started = False
        self._closed = False
        self.samples = 0
        self.batch_samples = max(1, int(batch_samples))
        self.orders_every = max(1, int(orders_every))
        self._orders_rows: dict[str, list[tuple[NDArray[np.int64], NDArray[np.int64], Any]]] = {}
        self._orders_hist: dict[str, tuple[NDArray[np.complex128], NDArray[np.int64]]] = {}
        self._orders_samples = 0
        self._batch: list[tuple[RigChunk | None, LoadChunk | None, StateChunk, MonitorChunk]] = []
        self._batch_n = 0

    # ------------------------------------------------------------------ sinks
    def start(self, path: str | Path | None = None, spawn: bool = False, connect_url: str | None = None, *,
              spawn_port: int = 9876) -> None:
        """Attach sinks: an ``.rrd`` file at ``path``, a spawned viewer (:func:`spawn_viewer`; OrbiterError saying why
        if none comes up), and/or a viewer at ``connect_url``.

        Sends the blueprint (:func:`~orbiter_ros.adapters.blueprint.make_blueprint`) as the default.
        """
        import rerun as rr

        from orbiter_ros.adapters.blueprint import make_blueprint

        sinks: list[Any] = []
        if path is not None:
            p = check_output_file(Path(path), f"{path}: the Rerun recording")
            sinks.append(rr.FileSink(str(p), write_footer=self.write_footer))
        if spawn:
            url, why = spawn_viewer(spawn_port)
            if url is None:
                raise OrbiterError(f"Rerun: {why}")
            sinks.append(rr.GrpcSink(url))
        if connect_url is not None:
            check_viewer_url(connect_url)
            try:
                sinks.append(rr.GrpcSink(connect_url))
            except RuntimeError as e:  # Rerun's own check of the endpoint
                raise OrbiterError(f"{connect_url!r} is not a Rerun viewer URL ({e})") from None
        if not sinks:
            raise ValueError("RerunLogger.start: give a path, spawn=True or a connect_url")
        bp = make_blueprint(self.design, exaggeration=self.exaggeration)
        try:
            self.rec.set_sinks(*sinks, default_blueprint=bp)
        except RuntimeError as e:  # Rerun could not open a sink (e.g. create the .rrd file)
            raise OrbiterError(f"Rerun: {e}") from None
        if spawn or connect_url is not None:
            self.rec.send_blueprint(bp, make_active=True, make_default=True)
        self._started = True

    # ------------------------------------------------------------------ static
    def log_static(self, pressure_names: Sequence[str] = (), probe_names: Sequence[str] = ()) -> None:
        """Static content: the scrolls, the contact points, series names/colours, the scale note."""
        import rerun as rr

        from orbiter_ros.model.constraints import build_constraints

        rec, d = self.rec, self.design
        tbp, h = d.body.baseplate_thickness_m, d.wrap.height_m
        k = self.exaggeration
        rec.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        fixed = [*_wrap_strips(d, tbp, tbp + h, +1.0), _circle(d.body.baseplate_radius_m * 1.05, tbp + h)]
        rec.log("scene/fixed_scroll", rr.LineStrips3D(fixed, colors=[(150, 150, 160)], radii=[2e-4]), static=True)
        orb = [
            *_wrap_strips(d, tbp, tbp + h, -1.0),
            _circle(d.body.baseplate_radius_m, 0.0), _circle(d.body.baseplate_radius_m, tbp),
            _circle(d.body.hub_outer_radius_m, 0.0), _circle(d.body.hub_outer_radius_m, -d.body.hub_length_m)]
        rec.log("scene/orbiting_scroll", rr.LineStrips3D(orb, colors=[(255, 180, 60)], radii=[2.5e-4]), static=True)
        rec.log("scene/scale", rr.TextDocument(
            f"Axial motion (z_o and tilts) drawn ×{k:g}; orbit translation true to scale.\n"
            f"Fixed scroll grey, orbiting scroll orange; contact points grey = open, coloured = in contact.",
            media_type=rr.MediaType.TEXT), static=True)
        cs = build_constraints(d)
        self._contact_paths: list[tuple[int, str]] = []
        for f, fam in enumerate(FAMILIES):
            if fam.startswith("flank"):
                continue
            sel = cs.family == f
            body = sel & (cs.kappa == 0.0)
            if body.any():
                path = f"scene/orbiting_scroll/contacts/{fam}"
                rec.log(path, rr.Points3D(cs.points_m[body]), static=True)
                self._contact_paths.append((f, path))
            fixed_pts = sel & (cs.kappa != 0.0)
            if fixed_pts.any():
                path = f"scene/fixed_contacts/{fam}"
                rec.log(path, rr.Points3D(cs.points_m[fixed_pts]), static=True)
                self._contact_paths.append((f, path))
        # series styles (names of multi-instance entities are per instance)
        for src, color in (("model", MODEL_COLOR), ("measured", MEASURED_COLOR)):
            for name in (TILT_ENTITY, *COORD_ENTITIES):
                rec.log(f"{src}/wobble/{name}", rr.SeriesLines(colors=[color], names=[f"{src} {name}"]), static=True)
            # colours only: static strips/positions would hide the temporal ones
            rec.log(f"{src}/tilt_trajectory", rr.LineStrips2D.from_fields(colors=[color], radii=[-1.5]), static=True)
            rec.log(f"{src}/tilt_trajectory/current", rr.Points2D.from_fields(colors=[color], radii=[-5.0]),
                    static=True)
        rec.log("error/q", rr.SeriesLines(names=[f"error {c}" for c in COORD_ENTITIES]), static=True)
        fam_colors = [FAMILY_COLORS[f] for f in FAMILIES]
        rec.log("contact/force", rr.SeriesLines(colors=fam_colors, names=list(FAMILIES)), static=True)
        rec.log(GAP_ENTITY, rr.SeriesLines(colors=fam_colors, names=list(FAMILIES)), static=True)
        for k in _MAIN_LOADS:
            rec.log(f"loads/{LOAD_COLUMNS[k]}", rr.SeriesLines(names=[LOAD_COLUMNS[k]]), static=True)
        rec.log("loads/in_plane", rr.SeriesLines(names=[LOAD_COLUMNS[k] for k in _IN_PLANE_LOADS]), static=True)
        if pressure_names:
            self._check_names(PRESSURE_ENTITY, pressure_names)
            rec.log(PRESSURE_ENTITY, rr.SeriesLines(names=list(pressure_names)), static=True)
        if probe_names:
            self._check_names(PROBE_ENTITY, probe_names)
            rec.log(PROBE_ENTITY, rr.SeriesLines(names=list(probe_names)), static=True)

    # ------------------------------------------------------------------ per chunk
    def _check_names(self, entity: str, names: Sequence[str]) -> None:
        """Multi-instance entities keep their instance names: a channel set change is an error."""
        known = self._instance_names.setdefault(entity, tuple(names))
        if tuple(names) != known:
            raise InputDataError(f"rerun: {entity} channels changed from {', '.join(known)} to {', '.join(names)}")

    def log_chunk(self, rig: RigChunk | None, loads: LoadChunk | None, state: StateChunk,
                  monitor: MonitorChunk) -> None:
        """Log ``N`` samples of one step (chunks of the same samples; ``rig``/``loads`` optional).

        Also logs ``monitor.events`` (do not pass them to :meth:`log_events` again). Measured wobble
        is logged when ``monitor.measured_q`` is present.
        """
        n = len(state)
        for name, c in (("rig", rig), ("loads", loads), ("monitor", monitor)):
            if c is not None and len(c) != n:
                raise InputDataError(f"rerun: {name} chunk has {len(c)} samples, the state chunk {n}")
        if rig is not None:
            self._check_names(PRESSURE_ENTITY, rig.pressure_names)
            if rig.probes_m is not None:
                self._check_names(PROBE_ENTITY, rig.probe_names)
        if n == 0:
            self.log_events(monitor.events)
            return
        if self._batch and _makeup(rig, loads, monitor) != _makeup(*self._batch[0][:2], self._batch[0][3]):
            self._log_batch()  # a chunk of another make-up: log what is gathered first
        self._batch.append((rig, loads, state, monitor))
        self._batch_n += n
        if self._batch_n >= self.batch_samples:
            self._log_batch()

    @property
    def gathered_samples(self) -> int:
        """Samples gathered by :meth:`log_chunk` and not yet logged (``batch_samples`` > 1)."""
        return self._batch_n

    def log_gathered(self) -> None:
        """Log the gathered chunks now (e.g. while the caller would wait anyway)."""
        self._log_batch()

    def _log_batch(self) -> None:
        """Log the gathered chunks as one."""
        b, self._batch, self._batch_n = self._batch, [], 0
        if len(b) == 1:
            self._log_chunk(*b[0])
        elif b:
            self._log_chunk(*(concat_chunks([c[k] for c in b]) for k in range(4)))

    def _log_chunk(self, rig: RigChunk | None, loads: LoadChunk | None, state: StateChunk,
                   monitor: MonitorChunk) -> None:
        n = len(state)
        cum = self._crank.unwrap(state.crank_rad)
        stamp = np.asarray(state.stamp_ns, dtype=np.int64)
        crank_deg = np.floor(np.degrees(cum)).astype(np.int64)
        self._contacts(stamp, crank_deg, np.asarray(state.active_points) > 0)
        self._recent = (np.asarray(state.t_s, dtype=np.float64), stamp, cum)
        self._log_orders(stamp, cum, {"model": np.asarray(state.q, dtype=np.float64),
                                      "measured": None if monitor.measured_q is None else
                                      np.asarray(monitor.measured_q, dtype=np.float64)})
        if self.decimate > 1:
            sel = np.flatnonzero((self.samples + np.arange(n)) % self.decimate == 0)
            self.samples += n
            if sel.size == 0:
                self.log_events(monitor.events)
                return
            rig, loads, state, monitor = _take(rig, sel), _take(loads, sel), _take(state, sel), _take(monitor, sel)
            cum, stamp, crank_deg = cum[sel], stamp[sel], crank_deg[sel]
        else:
            self.samples += n
        cols = _Columns(stamp, crank_deg)
        q = np.asarray(state.q, dtype=np.float64)
        sc = cols.scalars
        scale = np.asarray(COORD_SCALE)
        sc(f"model/wobble/{TILT_ENTITY}", np.asarray(monitor.tilt_rad, dtype=np.float64) * MRAD_PER_RAD)
        for k, name in enumerate(COORD_ENTITIES):
            sc(f"model/wobble/{name}", q[:, k] * scale[k])
        self._trajectory("model", cols, cum, stamp, q)
        if monitor.measured_q is not None:
            mq = np.asarray(monitor.measured_q, dtype=np.float64)
            sc(f"measured/wobble/{TILT_ENTITY}", np.hypot(mq[:, 1], mq[:, 2]) * MRAD_PER_RAD)
            for k, name in enumerate(COORD_ENTITIES):
                sc(f"measured/wobble/{name}", mq[:, k] * scale[k])
            err = np.asarray(monitor.error_q if monitor.error_q is not None else q - mq, dtype=np.float64)
            sc("error/q", err * scale[None, :])
            self._trajectory("measured", cols, cum, stamp, mq)
        sc("contact/force", np.asarray(state.contact_force_N, dtype=np.float64))
        sc(GAP_ENTITY, np.asarray(state.min_gap_m, dtype=np.float64) * UM_PER_M)
        if loads is not None:
            vals = np.asarray(loads.values, dtype=np.float64)
            for k in _MAIN_LOADS:
                sc(f"loads/{LOAD_COLUMNS[k]}", vals[:, k])
            sc("loads/in_plane", vals[:, _IN_PLANE_LOADS])
        if rig is not None:
            self._check_names(PRESSURE_ENTITY, rig.pressure_names)
            sc(PRESSURE_ENTITY, np.asarray(rig.pressures_pa, dtype=np.float64) * BAR_PER_PA)
            if rig.probes_m is not None:
                self._check_names(PROBE_ENTITY, rig.probe_names)
                sc(PROBE_ENTITY, np.asarray(rig.probes_m, dtype=np.float64) * UM_PER_M)
        # 3D: orbiter pose per sample
        cx, cy = orbit_centre_m(self.design, state.crank_rad)
        cols.one_per_row("scene/orbiting_scroll", "Transform3D:translation",
                         np.column_stack([cx, cy, self.exaggeration * q[:, 0]]))
        cols.one_per_row("scene/orbiting_scroll", "Transform3D:quaternion",
                         tilt_quaternions(q[:, 1], q[:, 2], self.exaggeration))
        cols.send(self.rec)
        self.log_events(monitor.events)
        self._maybe_flush()

    def _trajectory(self, src: str, cols: _Columns, cum: F64, stamp: NDArray[np.int64], q: F64) -> None:
        """Current point every sample (into ``cols``); a strip for every revolution completed in this chunk.

        Each strip is logged where its revolution completes (the next one's first sample), so the 2D view, showing
        the last 360° up to the time cursor, draws the latest complete revolution wherever the cursor is.
        """
        xy = np.column_stack([q[:, 1] * MRAD_PER_RAD, -q[:, 2] * MRAD_PER_RAD])  # mrad, y negated (2D view: +y down)
        cols.one_per_row(f"{src}/tilt_trajectory/current", "Points2D:positions", xy)
        prev_cum, prev_xy = self._traj.get(src, (np.zeros(0), np.zeros((0, 2))))
        bc = np.concatenate([prev_cum, cum])
        bxy = np.concatenate([prev_xy, xy])
        rev = np.floor(bc / TWO_PI).astype(np.int64)
        first_new = len(prev_cum)
        bounds = np.flatnonzero(np.diff(rev) != 0) + 1  # where a revolution begins
        strips, at = [], []
        for j, i in enumerate(bounds):
            if i < max(first_new, 1):
                continue  # completed in an earlier chunk
            lo = int(bounds[j - 1]) if j > 0 else 0
            if rev[lo] == rev[i] - 1 and i - lo >= 2:  # (the run's first revolution may be partial)
                strips.append(bxy[lo:i])
                at.append(int(i))
        if strips:  # one row per strip, the Arrow column built directly (rr.LineStrips2D.columns: ~9 µs a strip)
            ix = np.asarray(at) - first_new
            sc = _Columns(stamp[ix], np.floor(np.degrees(bc[at])).astype(np.int64))
            sc._field(f"{src}/tilt_trajectory", *_component("LineStrips2D:strips")[0], _strips_rows(strips))
            sc.send(self.rec)
        keep = rev >= rev[-1] - 1  # the current and the previous revolution (bounded)
        self._traj[src] = (bc[keep][-20000:], bxy[keep][-20000:])

    def _log_orders(self, stamp: NDArray[np.int64], cum: F64, q: dict[str, F64 | None]) -> None:
        """The wobble by crank order of the motions ``q`` (``model``, ``measured``; every sample, before any
        decimation): the whole revolutions completed in this chunk, gathered and sent every :attr:`orders_every`
        samples (:meth:`_send_orders`)."""
        for src, x in q.items():
            a = self._orders.get(src)
            if x is None:
                if a is not None:
                    a.break_stream()  # samples without probe readings: the open revolutions are not whole
                continue
            if a is None:
                a = self._orders[src] = OrderAnalyzer(3, ORDER_MAX, ORDER_REVOLUTIONS)
            w = a.update(cum, x)
            if len(w):
                self._orders_rows.setdefault(src, []).append(
                    (stamp[w.sample], np.floor(np.degrees(cum[w.sample])).astype(np.int64), w))
        self._orders_samples += len(stamp)
        if self._orders_samples >= self.orders_every:
            self._send_orders()

    def _send_orders(self) -> None:
        """Send the gathered revolutions: a row of each bar chart of :data:`ORDER_ENTITIES` per revolution, at the
        sample that completed it, the average of the last ``ORDER_REVOLUTIONS`` up to it; one record batch (the
        sources' rows together when they fall on the same samples: Rerun's cost is per entity and batch)."""
        gathered, self._orders_rows, self._orders_samples = self._orders_rows, {}, 0
        sends: list[tuple[NDArray[np.int64], NDArray[np.int64], list[tuple[str, NDArray[np.int64], list[F64]]]]] = []
        for src, rs in gathered.items():
            st, cr = np.concatenate([r[0] for r in rs]), np.concatenate([r[1] for r in rs])
            c = np.concatenate([r[2].coefficients for r in rs])
            pieces = np.concatenate([r[2].pieces for r in rs])
            h_c, h_p = self._orders_hist.get(src, (c[:0], pieces[:0]))
            all_c, all_p = np.concatenate([h_c, c]), np.concatenate([h_p, pieces])
            avg, fewest = running_average(all_c, all_p, ORDER_REVOLUTIONS, len(c))
            cut = len(all_c) - (ORDER_REVOLUTIONS - 1)  # the history the next averages need
            self._orders_hist[src] = (all_c[max(cut, 0):], all_p[max(cut, 0):])
            kmax = orders_shown(fewest)
            ok = kmax >= 1
            if not ok.any():
                continue
            lens, avg, st, cr = kmax[ok].astype(np.int64), avg[ok], st[ok], cr[ok]
            mask = np.arange(ORDER_MAX)[None, :] < lens[:, None]  # (rows, ORDER_MAX): the orders each row has
            x_bar = np.broadcast_to(np.arange(1, ORDER_MAX + 1, dtype=np.float64), mask.shape)[mask] + _ORDER_SHIFT[src]
            flats = [np.abs(avg[:, :, 0])[mask] * UM_PER_M,  # z_o (µm), the largest tilt (mrad), the abscissa
                     tilt_ellipse_semi_major(avg[:, :, 1], avg[:, :, 2])[mask] * MRAD_PER_RAD, x_bar]
            if sends and np.array_equal(sends[-1][0], st):
                sends[-1][2].append((src, lens, flats))
            else:
                sends.append((st, cr, [(src, lens, flats)]))
        for st, cr, groups in sends:
            n = len(st)
            cols = _Columns(st, cr)
            for src, lens, (z_um, tilt_mrad, x_bar) in groups:
                widths = _float_rows(np.full(int(lens.sum()), ORDER_BAR_WIDTH), lens, "BarChart:widths")
                color = _uint32_rows(np.full(n, _ORDER_RGBA[src], dtype=np.uint32), "BarChart:color")
                abscissa = _tensor_rows(x_bar, lens)
                for name, v in zip(ORDER_ENTITIES, (z_um, tilt_mrad), strict=True):
                    path = f"{src}/orders/{name}"
                    for component, arr in (("BarChart:values", _tensor_rows(v, lens)), ("BarChart:abscissa", abscissa),
                                           ("BarChart:widths", widths), ("BarChart:color", color)):
                        cols._field(path, *_component(component)[0], arr)
            cols.send(self.rec)

    def _contacts(self, stamp: NDArray[np.int64], crank_deg: NDArray[np.int64], active: NDArray[np.bool_]) -> None:
        """Recolour the 3D contact points of a family only where its contact state changes."""
        prev = self._active if self._active_known else ~active[0]
        change = np.vstack([prev[None, :], active]).astype(np.int8)
        ch = np.diff(change, axis=0) != 0
        for f, path in getattr(self, "_contact_paths", []):
            rows = np.flatnonzero(ch[:, f])
            if rows.size == 0:
                continue
            on = active[rows, f]
            cols = _Columns(stamp[rows], crank_deg[rows])
            cols.one_per_row(path, "Points3D:colors", np.where(on, _FAMILY_RGBA[f], _INACTIVE_RGBA))
            cols.one_per_row(path, "Points3D:radii", np.where(on, 1.5e-3, 5e-4))
            cols.send(self.rec)
        self._active = active[-1].copy()
        self._active_known = True

    # ------------------------------------------------------------------ events
    def log_events(self, events: Sequence[ContactEvent]) -> None:
        """One TextLog line per finished contact episode, at its release time and crank angle."""
        if self._batch:
            self._log_batch()  # the events are located on the last logged chunk
        if not events:
            return
        rel_t = np.array([e.release_t_s for e in events])
        rel_c = np.array([e.release_crank_rad for e in events])
        stamps, cum = self._locate(rel_t, rel_c)
        texts = [f"{e.family}: contact {math.degrees(e.onset_crank_rad) % 360:.1f}° → "
                 f"{math.degrees(e.release_crank_rad) % 360:.1f}°, {e.duration_s * 1e3:.3f} ms, "
                 f"peak {e.peak_force_N:.4g} N" for e in events]
        cols = _Columns(stamps, np.floor(np.degrees(cum)).astype(np.int64))
        cols.one_per_row("contact/events", "TextLog:text", texts)
        cols.one_per_row("contact/events", "TextLog:level", ["INFO"] * len(texts))
        cols.send(self.rec)

    def _locate(self, t_s: F64, crank_rad: F64) -> tuple[NDArray[np.int64], F64]:
        """Stamps (ns) and cumulative crank angles (rad) of run times ``t_s``.

        Interpolated on the last chunk; outside it, offset from its last sample in time and, for the
        crank angle, the nearest angle congruent to ``crank_rad`` not after the last sample.
        """
        if self._recent is None:
            return np.zeros(len(t_s), dtype=np.int64), np.mod(crank_rad, TWO_PI)
        ts, st, cum = self._recent
        last_cum = self._crank.last_cum_rad
        stamp = (st[-1] + np.round((t_s - ts[-1]) * 1e9)).astype(np.int64)
        c = last_cum - np.mod(last_cum - crank_rad, TWO_PI)
        if len(ts) > 1:
            inside = (t_s >= ts[0]) & (t_s <= ts[-1])
            rel = np.interp(t_s[inside], ts, (st - st[0]).astype(np.float64))
            stamp[inside] = np.round(rel).astype(np.int64) + st[0]
            c[inside] = np.interp(t_s[inside], ts, cum)
        return stamp, c

    # ------------------------------------------------------------------ flushing
    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_every_s:
            self.rec.flush(timeout_sec=0.0)
            self._last_flush = now

    def flush(self, timeout_s: float = 10.0) -> None:
        """Push everything logged so far to the sinks (blocking up to ``timeout_s``)."""
        self._log_batch()
        if self._orders_rows:
            self._send_orders()
        self.rec.flush(timeout_sec=timeout_s)

    def close(self, timeout_s: float = 30.0) -> str | None:
        """Flush and close the sinks (writes the ``.rrd`` footer), waiting up to ``timeout_s`` for a viewer to take
        what is pending. Idempotent. Returns a warning if a sink could not take everything (a viewer that never
        answered: Rerun drops its messages after ~5 s), else None; the ``.rrd`` file is complete either way."""
        if self._closed:
            return None
        if self._batch:
            self._log_batch()
        if self._orders_rows:
            self._send_orders()
        self._closed = True
        warning = None
        if self._started:
            try:
                self.rec.flush(timeout_sec=timeout_s)
            except RuntimeError as e:  # "Flush timed out - not all log messages were sent"
                warning = f"Rerun: {e} (a live viewer that could not be reached; any .rrd file is complete)"
            # Rerun's disconnect waits without end for a gRPC peer that took the connection but never answers: on
            # a thread, given timeout_s; past it, the process must not wait for it at exit either
            import threading

            done = threading.Thread(target=self.rec.disconnect, name="rerun-disconnect", daemon=True)
            done.start()
            done.join(timeout_s)
            if done.is_alive():
                import rerun as rr

                rr.unregister_shutdown()
                warning = (f"Rerun: the viewer did not close its stream within {timeout_s:g} s; left behind (a "
                           "live viewer that took the connection but did not answer)")
        return warning

    def __enter__(self) -> RerunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
"""Where a Rerun viewer started with ``rerun`` on this machine listens (the monitor's ``rerun: connect``)."""
VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
"""The URL schemes of a Rerun viewer's gRPC endpoint (``rr.GrpcSink``), e.g. ``rerun+http://127.0.0.1:9876/proxy``."""


def check_viewer_url(url: str) -> tuple[str, int]:
    """``(host, port)`` of a Rerun viewer's gRPC endpoint ``url``; OrbiterError naming it if it is not one."""
    from urllib.parse import urlsplit

    if not url.startswith(VIEWER_SCHEMES):
        raise OrbiterError(f"{url!r} is not a Rerun viewer URL (it starts with {', '.join(VIEWER_SCHEMES)}; "
                           "e.g. rerun+http://127.0.0.1:9876/proxy)")
    try:
        u = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
        return u.hostname or "127.0.0.1", u.port or 9876
    except ValueError as e:
        raise OrbiterError(f"{url!r} is not a Rerun viewer URL ({e})") from None


_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes((0, 0, 0, 4, 0, 0, 0, 0, 0))
"""The HTTP/2 client connection preface and an empty SETTINGS frame: a gRPC server (a Rerun viewer) answers with
its own SETTINGS frame (frame type 4 on stream 0) at once."""


def viewer_warning(url: str, timeout_s: float = 1.0) -> str | None:
    """A warning if no Rerun viewer answers at ``url`` now, else None: a TCP connect, then (``rerun+http``) an
    HTTP/2 handshake, each within ``timeout_s``. The callers then go on without the viewer: against a port that
    takes the connection but does not speak gRPC, Rerun's sink blocks its recording stream for good (at the
    start, in ``set_sinks``); against nothing, it stalls the logging (~5 s at the start, ~35 s at the close)."""
    import socket

    host, port = check_viewer_url(url)
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:
            if url.startswith("rerun+https://"):  # TLS: the connect is all we check
                return None
            s.sendall(_H2_PREFACE)
            head = b""
            while len(head) < 9:
                got = s.recv(9 - len(head))
                if not got:
                    break
                head += got
    except TimeoutError:
        return f"something takes connections at {url} but does not answer as a Rerun viewer within {timeout_s:g} s"
    except OSError as e:
        return f"no Rerun viewer answers at {url} ({e.strerror or e})"
    if len(head) < 9 or head[3] != 4 or head[5:9] != bytes(4):
        return f"something answers at {url} but not as a Rerun viewer (no HTTP/2 handshake: {head[:9]!r})"
    return None


VIEWER_SETTLE_S = 2.0
"""A spawned viewer must still answer this long after it first did (s): its gRPC server comes up before its
window, and one that cannot open its window (no X server at ``DISPLAY``) answered once and then exited ~0.25 s
later (seen in CI on a slow host: the replay then streamed to nothing and waited 40 s at its close)."""


def spawn_viewer(port: int = 9876, timeout_s: float = 5.0) -> tuple[str | None, str | None]:
    """Start a Rerun viewer process listening on ``port`` (or use one already answering there): ``(its URL, None)``
    once it answers (:func:`viewer_warning`), else ``(None, why)``. Nothing is spawned where no window can open
    (Linux with neither ``DISPLAY`` nor ``WAYLAND_DISPLAY``: an SSH session, a container) or without the ``rerun``
    executable (on ``PATH`` or next to this Python, where ``pip install rerun-sdk`` puts it); a viewer that does not
    answer within ``timeout_s`` after Rerun's own wait for it (~6 s: it exited, e.g. no X server or GPU driver), or
    no longer answers :data:`VIEWER_SETTLE_S` after it first did, is given up. Rerun's own spawn raises for a
    missing executable, and for a viewer that died let the recording stall ~40 s and then drop the stream."""
    import os
    import shutil
    import sys

    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if viewer_warning(url, timeout_s=0.5) is None:
        return url, None
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return None, "no display here (DISPLAY and WAYLAND_DISPLAY are unset), so no Rerun viewer window can open"
    beside = Path(sys.executable).parent / "rerun"
    exe = shutil.which("rerun") or (str(beside) if beside.is_file() else None)
    if exe is None:
        return None, "no Rerun viewer executable ('rerun', from the rerun-sdk package) on PATH or next to Python"
    import rerun as rr

    # (a recording of its own: rr.spawn ignores the call when no global recording is initialised)
    rr.spawn(port=port, connect=False, executable_path=exe, hide_welcome_screen=True,
             recording=rr.RecordingStream("orbiter_ros_viewer"))
    t_end = time.monotonic() + timeout_s
    while (why := viewer_warning(url)) is not None and time.monotonic() < t_end:
        time.sleep(0.2)
    if why is not None:
        return None, f"the Rerun viewer started ({exe}) did not answer at {url} within {timeout_s:g} s"
    time.sleep(VIEWER_SETTLE_S)
    if viewer_warning(url) is not None:
        return None, (f"the Rerun viewer started ({exe}) answered at {url}, then did not answer "
                      f"{VIEWER_SETTLE_S:g} s later (it exited: could it open its window?)")
    return url, None


def live_viewer(spawn: bool = False, url: str | None = None) -> tuple[str | None, str | None]:
    """The live viewer to stream to: ``(its URL, None)`` for a viewer spawned now (``spawn``,
    :func:`spawn_viewer`) or the one answering at ``url`` (:func:`viewer_warning`); ``(None, why)`` when none
    answers, and ``(None, None)`` when none was asked for. A caller given ``why`` goes on without a viewer."""
    if spawn:
        got, why = spawn_viewer()
        return (got, None) if got is not None else (None, f"not spawning a Rerun viewer: {why}")
    if url is None:
        return None, None
    return (url, None) if (warn := viewer_warning(url)) is None else (None, warn)


def entity_paths(measured: bool = False, probes: bool = False, rig: bool = True,
                 loads: bool = True) -> dict[str, tuple[str, ...]]:
    """The per-sample scalar entities :meth:`RerunLogger.log_chunk` writes -> instance names.

    Single-series entities have one instance named after the entity's last part; the packed ones
    (``contact/force``, ``contact/min_gap_um``, ``loads/in_plane``, ``error/q``) list their instances
    (``pressures_bar`` and ``measured/probes_um`` are named by the rig's channels and given as ``()``).
    Units: the last part of the path says it (wobble in µm and mrad, :data:`COORD_ENTITIES`; ``error/q`` as the
    wobble; the contact force and loads in N and N·m; pressures in bar).
    """
    out: dict[str, tuple[str, ...]] = {f"model/wobble/{TILT_ENTITY}": (TILT_ENTITY,)}
    out.update({f"model/wobble/{c}": (c,) for c in COORD_ENTITIES})
    if measured:
        out[f"measured/wobble/{TILT_ENTITY}"] = (TILT_ENTITY,)
        out.update({f"measured/wobble/{c}": (c,) for c in COORD_ENTITIES})
        out["error/q"] = COORD_ENTITIES
    out["contact/force"] = FAMILIES
    out[GAP_ENTITY] = FAMILIES
    if loads:
        out.update({f"loads/{LOAD_COLUMNS[k]}": (LOAD_COLUMNS[k],) for k in _MAIN_LOADS})
        out["loads/in_plane"] = tuple(LOAD_COLUMNS[k] for k in _IN_PLANE_LOADS)
    if rig:
        out[PRESSURE_ENTITY] = ()
    if probes:
        out[PROBE_ENTITY] = ()
    return out
