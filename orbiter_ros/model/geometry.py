"""Scroll geometry: orbit centre, chambers (areas, centroids, volumes), wraps, as functions of crank angle.

Convention: Bell, Groll, Braun, Horton & Lemort (2014) (see :mod:`orbiter_ros.model.involute`).
The fixed scroll's wrap is the involute pair ``phi_i0`` (inner) / ``phi_o0`` (outer) in the fixed
frame; the orbiting wrap is the fixed one rotated by pi about the origin and translated by the
orbit centre ``c = r_o (cos psi, sin psi)``, ``psi = phi_ie - pi/2 - theta`` (crank angle ``theta``,
so ``psi' = -Omega``). The conjugate (flank contact) points of side 1 lie on the fixed inner
involute at ``phi_c,j = phi_ie - theta - 2 pi j`` (touching the orbiting outer involute at
``phi_c,j - pi``); side 2 is side 1 mirrored through the point ``c / 2``.

Chambers (fixed names, area 0 when absent): suction ``s1, s2`` (open at the outer end, closing at
``theta = 2 pi``), compression pairs ``c1.k, c2.k`` (``k = 1`` outermost ... ``N_c,max``), and the
discharge region inside the innermost contacts: ``dd`` for ``theta`` in ``[0, theta_d)`` (sealed
from the innermost pair ``c1.N, c2.N`` by their inner contacts), ``ddd`` for ``theta`` in
``[theta_d, 2 pi)`` (that pair has opened into it: ``ddd`` = old ``dd`` + ``c1.N`` + ``c2.N``).

Documented simplification (docs/model.md): the wraps' inner ends are closed by a straight
segment from the inner involute at ``phi_is`` to the outer involute at ``phi_os`` (no two-arc /
PMP discharge profile), so there are no separate discharge pockets: ``d1, d2`` keep their
Bell et al. names for data compatibility but always have area 0.

Areas and first moments come from Green's theorem along the exact boundary curves
(Gauss-Legendre on the involute arcs, closed form on the straight segments).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.errors import DesignError
from orbiter_ros.model.involute import involute_xy

if TYPE_CHECKING:
    from orbiter_ros.model.design import Design, WrapGeometry

TWO_PI = 2.0 * math.pi
_GX, _GW = np.polynomial.legendre.leggauss(64)

Arc = tuple[str, str, NDArray[np.float64], NDArray[np.float64]]  # (scroll 'F'|'O', 'i'|'o', phi_from, phi_to)


def _wrap_of(geom_or_wrap: Any) -> WrapGeometry:
    if isinstance(geom_or_wrap, ScrollGeometry):
        return geom_or_wrap.wrap
    if hasattr(geom_or_wrap, "wrap") and hasattr(geom_or_wrap.wrap, "phi_ie_rad"):
        return geom_or_wrap.wrap  # a Design
    return geom_or_wrap  # type: ignore[no-any-return]


def orbit_angle_rad(geom_or_wrap: Any, crank_rad: ArrayLike) -> NDArray[np.float64]:
    """Orbit angle ``psi = phi_ie - pi/2 - theta`` (rad) of the orbit centre for crank angle ``theta`` (rad)."""
    w = _wrap_of(geom_or_wrap)
    return w.phi_ie_rad - 0.5 * math.pi - np.asarray(crank_rad, dtype=np.float64)


def orbit_centre_m(wrap: Any, crank_rad: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Orbit centre ``c = r_o (cos psi, sin psi)`` (m, fixed frame) at crank angle ``crank_rad``."""
    w = _wrap_of(wrap)
    psi = orbit_angle_rad(w, crank_rad)
    return w.r_o_m * np.cos(psi), w.r_o_m * np.sin(psi)


@dataclass(frozen=True)
class ChamberSet:
    """Chambers at N crank angles: areas (m²), centroids (m, fixed frame), volumes (m³), dV/dθ (m³/rad).

    Arrays of shape ``(N, len(names))``; absent chambers have area 0 and centroid (0, 0).
    """

    crank_rad: NDArray[np.float64]
    names: tuple[str, ...]
    area_m2: NDArray[np.float64]
    centroid_x_m: NDArray[np.float64]
    centroid_y_m: NDArray[np.float64]
    volume_m3: NDArray[np.float64]
    dvolume_dcrank_m3_per_rad: NDArray[np.float64]
    orbit_x_m: NDArray[np.float64]
    orbit_y_m: NDArray[np.float64]

    def column(self, name: str) -> int:
        """Column index of chamber ``name``."""
        return self.names.index(name)


class ScrollGeometry:
    """Chamber geometry of a symmetric involute scroll set (Bell et al. 2014), vectorised over crank angle.

    The data model keeps both wraps' parameters separately (``fixed``/``orbiting``) so asymmetric
    wraps can be added; only the symmetric case is implemented (both from one ``WrapGeometry``).
    """

    def __init__(self, wrap: WrapGeometry) -> None:
        self.wrap = wrap
        w = wrap
        self.rb = w.r_b_m
        self.phi_i0, self.phi_o0 = w.phi_i0_rad, w.phi_o0_rad
        self.phi_is, self.phi_os, self.phi_ie = w.phi_is_rad, w.phi_os_rad, w.phi_ie_rad
        self.h = w.height_m
        self.ro = w.r_o_m
        self.t = w.thickness_m
        if not self.phi_os <= self.phi_is <= self.phi_os + math.pi + 1e-12:
            raise DesignError("wrap.phi_is_rad", f"this discharge geometry needs phi_os <= phi_is <= phi_os + pi; "
                              f"got phi_is = {self.phi_is:g}, phi_os = {self.phi_os:g}")
        self.n_c_max = math.floor((self.phi_ie - self.phi_os - math.pi) / TWO_PI)
        if self.n_c_max < 1:
            raise DesignError("wrap.phi_ie_rad", "phi_ie - phi_os - pi must be >= 2 pi for one compression pair")
        self.theta_d = self.phi_ie - self.phi_os - math.pi - TWO_PI * self.n_c_max
        names = ["s1", "s2"]
        for k in range(1, self.n_c_max + 1):
            names += [f"c1.{k}", f"c2.{k}"]
        names += ["d1", "d2", "dd", "ddd"]
        self.names: tuple[str, ...] = tuple(names)
        self._col = {n: i for i, n in enumerate(self.names)}

    # ------------------------------------------------------------------ design figures
    @property
    def discharge_angle_rad(self) -> float:
        """Discharge angle ``theta_d = phi_ie - phi_os - pi - 2 pi N_c,max`` (rad)."""
        return self.theta_d

    @property
    def displacement_m3(self) -> float:
        """Displacement ``V_disp = 2 V_c1.1(theta=0) = -2 pi h r_b r_o (3 pi - 2 phi_ie + phi_i0 + phi_o0)`` (m³)."""
        return float(2.0 * self.chambers([0.0]).volume_m3[0, self._col["c1.1"]])

    @property
    def volume_ratio(self) -> float:
        """Built-in volume ratio ``V_c1.1(0) / V_c1.Nc,max(theta_d)``."""
        v0 = self.chambers([0.0]).volume_m3[0, self._col["c1.1"]]
        vd = self._raw(np.array([self.theta_d]), 0)[0][0, self._col[f"c1.{self.n_c_max}"]] * self.h
        return float(v0 / vd)

    def n_pairs(self, crank_rad: ArrayLike) -> NDArray[np.int64]:
        """Number of compression pairs ``N_c(theta)`` (``N_c,max`` before ``theta_d``, one less after)."""
        th = np.mod(np.asarray(crank_rad, dtype=np.float64), TWO_PI)
        return np.where(th < self.theta_d, self.n_c_max, self.n_c_max - 1).astype(np.int64)

    # ------------------------------------------------------------------ curves
    def _pt(self, scroll: str, which: str, phi: NDArray[np.float64], cx: NDArray[np.float64],
            cy: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        x, y = involute_xy(self.rb, phi, self.phi_i0 if which == "i" else self.phi_o0)
        if scroll == "O":
            return cx - x, cy - y
        return x, y

    def _dpt(self, scroll: str, which: str,
             phi: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        s = self.rb * (phi - (self.phi_i0 if which == "i" else self.phi_o0))
        dx, dy = s * np.cos(phi), s * np.sin(phi)
        return (-dx, -dy) if scroll == "O" else (dx, dy)

    def _green(self, arcs: Sequence[Arc], cx: NDArray[np.float64],
               cy: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Area and first moments (∫x dA, ∫y dA) of the region bounded by ``arcs`` joined by straight lines.

        Green's theorem: ``A = ½∮(x dy - y dx)``, ``Sx = ½∮x² dy``, ``Sy = -½∮y² dx``; positive orientation enforced.
        """
        A = np.zeros_like(cx)
        Sx = np.zeros_like(cx)
        Sy = np.zeros_like(cx)
        ends = []
        for scroll, which, a, b in arcs:
            a = np.asarray(a, dtype=np.float64)
            b = np.asarray(b, dtype=np.float64)
            half = 0.5 * (b - a)
            phi = (0.5 * (a + b))[:, None] + half[:, None] * _GX[None, :]
            x, y = self._pt(scroll, which, phi, cx[:, None], cy[:, None])
            dx, dy = self._dpt(scroll, which, phi)
            w = _GW[None, :] * half[:, None]
            A += 0.5 * np.sum(w * (x * dy - y * dx), axis=1)
            Sx += 0.5 * np.sum(w * x * x * dy, axis=1)
            Sy -= 0.5 * np.sum(w * y * y * dx, axis=1)
            ends.append((self._pt(scroll, which, a, cx, cy), self._pt(scroll, which, b, cx, cy)))
        for k in range(len(ends)):
            (x0, y0) = ends[k][1]
            (x1, y1) = ends[(k + 1) % len(ends)][0]
            ddx, ddy = x1 - x0, y1 - y0
            A += 0.5 * (x0 * y1 - x1 * y0)
            Sx += 0.5 * ddy * (x0 * x0 + x0 * ddx + ddx * ddx / 3.0)
            Sy -= 0.5 * ddx * (y0 * y0 + y0 * ddy + ddy * ddy / 3.0)
        sgn = np.where(A < 0, -1.0, 1.0)
        return A * sgn, Sx * sgn, Sy * sgn

    def _contact(self, th: NDArray[np.float64], j: int) -> NDArray[np.float64]:
        """Side-1 contact angle ``phi_c,j = phi_ie - theta - 2 pi j`` on the fixed inner involute (rad)."""
        return self.phi_ie - th - TWO_PI * j

    def _crescent(self, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> list[Arc]:
        """Side-1 crescent: fixed inner ``[lo, hi]`` and orbiting outer ``[lo - pi, hi - pi]``."""
        return [("F", "i", lo, hi), ("O", "o", hi - math.pi, lo - math.pi)]

    def _central(self, pc: NDArray[np.float64]) -> list[Arc]:
        """Region inside the innermost contacts at ``pc`` (fixed inner) / ``pc - pi`` (fixed outer)."""
        n = np.full_like(pc, self.phi_is)
        s = np.full_like(pc, self.phi_os)
        return [("F", "i", pc, n), ("F", "o", s, pc - math.pi), ("O", "i", pc, n), ("O", "o", s, pc - math.pi)]

    def side1_arcs(self, th: NDArray[np.float64], regime: int) -> dict[str, list[Arc]]:
        """Boundary arcs of the side-1 chambers and of the discharge region (``dd`` in regime 0, ``ddd`` in 1)."""
        nc = self.n_c_max - regime
        out: dict[str, list[Arc]] = {"s1": self._crescent(self._contact(th, 0), np.full_like(th, self.phi_ie))}
        for k in range(1, nc + 1):
            out[f"c1.{k}"] = self._crescent(self._contact(th, k), self._contact(th, k - 1))
        out["ddd" if regime == 1 else "dd"] = self._central(self._contact(th, nc))
        return out

    def _raw(self, th: NDArray[np.float64], regime: int) -> tuple[NDArray[np.float64], ...]:
        """Areas, first moments (N, n) at crank angles ``th`` evaluated in a fixed regime (analytic continuation)."""
        cx, cy = orbit_centre_m(self.wrap, th)
        n = len(self.names)
        A = np.zeros((th.size, n))
        Sx = np.zeros((th.size, n))
        Sy = np.zeros((th.size, n))
        for name, arc in self.side1_arcs(th, regime).items():
            a, sx, sy = self._green(arc, cx, cy)
            i = self._col[name]
            A[:, i], Sx[:, i], Sy[:, i] = a, sx, sy
            if name in ("dd", "ddd"):
                continue
            j = self._col[name.replace("1", "2", 1)]
            A[:, j], Sx[:, j], Sy[:, j] = a, cx * a - sx, cy * a - sy  # mirror through c/2
        return A, Sx, Sy

    def regimes(self, crank_rad: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """``theta mod 2 pi`` and the mask of samples after the discharge angle (regime 1)."""
        th = np.mod(np.atleast_1d(np.asarray(crank_rad, dtype=np.float64)), TWO_PI)
        return th, th >= self.theta_d

    # ------------------------------------------------------------------ public chamber API
    def chambers(self, crank_rad: ArrayLike) -> ChamberSet:
        """Every chamber's area, centroid, volume and dV/dθ at the crank angles (rad); vectorised."""
        th, after = self.regimes(crank_rad)
        if not np.all(np.isfinite(th)):
            raise ValueError("crank angle must be finite")
        n = len(self.names)
        A = np.zeros((th.size, n))
        Sx = np.zeros_like(A)
        Sy = np.zeros_like(A)
        dA = np.zeros_like(A)
        eps = 1e-5
        for regime, mask in ((0, ~after), (1, after)):
            if not mask.any():
                continue
            t = th[mask]
            a, sx, sy = self._raw(t, regime)
            A[mask], Sx[mask], Sy[mask] = a, sx, sy
            ap = self._raw(t + eps, regime)[0]
            am = self._raw(t - eps, regime)[0]
            dA[mask] = (ap - am) / (2 * eps)
        present = A > 0
        dA = np.where(present | (dA != 0), dA, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            gx = np.where(present, Sx / np.where(present, A, 1.0), 0.0)
            gy = np.where(present, Sy / np.where(present, A, 1.0), 0.0)
        cx, cy = orbit_centre_m(self.wrap, th)
        return ChamberSet(crank_rad=th, names=self.names, area_m2=A, centroid_x_m=gx, centroid_y_m=gy,
                          volume_m3=A * self.h, dvolume_dcrank_m3_per_rad=dA * self.h, orbit_x_m=cx, orbit_y_m=cy)

    def chamber_volumes_m3(self, crank_rad: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Chamber volumes ``V = A h`` (m³) by name, arrays over the crank angles (rad); 0 where absent."""
        cs = self.chambers(crank_rad)
        return {n: cs.volume_m3[:, i] for i, n in enumerate(self.names)}

    def dvolume_dcrank_m3_per_rad(self, crank_rad: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """dV/dθ (m³/rad) by name (central difference of the exact volume within the regime)."""
        cs = self.chambers(crank_rad)
        return {n: cs.dvolume_dcrank_m3_per_rad[:, i] for i, n in enumerate(self.names)}

    def chamber_areas_m2(self, crank_rad: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Chamber projected areas (m²) by name."""
        cs = self.chambers(crank_rad)
        return {n: cs.area_m2[:, i] for i, n in enumerate(self.names)}

    # ------------------------------------------------------------------ outlines and point location
    def _sample_arcs(self, arcs: Sequence[Arc], cx: float, cy: float, dphi: float) -> NDArray[np.float64]:
        pts = []
        for scroll, which, a, b in arcs:
            a0, b0 = float(np.asarray(a).ravel()[0]), float(np.asarray(b).ravel()[0])
            m = max(2, math.ceil(abs(b0 - a0) / dphi) + 1)
            phi = np.linspace(a0, b0, m)
            x, y = self._pt(scroll, which, phi, np.asarray(cx), np.asarray(cy))
            pts.append(np.column_stack([x, y]))
        return np.concatenate(pts)

    def chamber_outlines(self, crank_rad: float, dphi_rad: float = 0.005) -> dict[str, NDArray[np.float64]]:
        """Closed polygons (M x 2, m, fixed frame) of the chambers present at one crank angle (by name)."""
        th, after = self.regimes([crank_rad])
        regime = int(after[0])
        t = th[:1]
        cx, cy = (float(v[0]) for v in orbit_centre_m(self.wrap, t))
        arcs = self.side1_arcs(t, regime)
        out: dict[str, NDArray[np.float64]] = {}
        c = np.array([cx, cy])
        for name, arc in arcs.items():
            p = self._sample_arcs(arc, cx, cy, dphi_rad)
            out[name] = p
            if name not in ("dd", "ddd"):
                out[name.replace("1", "2", 1)] = c - p
        return out

    def wrap_outlines(self, crank_rad: float,
                      dphi_rad: float = 0.005) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Closed cross-section polygons (M x 2, m, fixed frame) of the fixed and the orbiting wrap."""
        cx, cy = (float(np.asarray(v).ravel()[0]) for v in orbit_centre_m(self.wrap, crank_rad))
        arcs: list[Arc] = [("F", "i", np.array([self.phi_is]), np.array([self.phi_ie])),
                           ("F", "o", np.array([self.phi_ie]), np.array([self.phi_os]))]
        f = self._sample_arcs(arcs, 0.0, 0.0, dphi_rad)
        return f, np.array([cx, cy]) - f

    def wrap_polylines(self, crank_rad: float, dphi_rad: float = 0.005) -> dict[str, NDArray[np.float64]]:
        """Closed polylines (M x 2, first point repeated, m) ``fixed`` and ``orbiting`` for plots and 3D views."""
        f, o = self.wrap_outlines(crank_rad, dphi_rad)
        return {"fixed": np.vstack([f, f[:1]]), "orbiting": np.vstack([o, o[:1]])}

    @cached_property
    def _fixed_wrap_polygon(self) -> Any:
        """The fixed wrap's cross-section (~18,000 vertices) as a prepared shapely polygon: a point query is
        ~4 µs instead of ~260 µs with ``matplotlib.path.Path.contains_points`` (the same answers)."""
        import shapely

        poly = shapely.Polygon(self.wrap_outlines(0.0, 0.002)[0])
        shapely.prepare(poly)
        return poly

    def in_fixed_wrap(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.bool_]:
        """True where fixed-frame points lie inside the fixed wrap's cross-section."""
        import shapely

        x = np.asarray(np.ravel(x_m), dtype=np.float64)
        y = np.asarray(np.ravel(y_m), dtype=np.float64)
        return np.asarray(shapely.contains_xy(self._fixed_wrap_polygon, x, y), dtype=bool)

    def in_orbiting_wrap(self, x_m: ArrayLike, y_m: ArrayLike, crank_rad: ArrayLike) -> NDArray[np.bool_]:
        """True where fixed-frame points lie under the orbiting wrap (its tip) at the crank angles."""
        cx, cy = orbit_centre_m(self.wrap, crank_rad)
        qx = cx - np.asarray(x_m, dtype=np.float64)
        qy = cy - np.asarray(y_m, dtype=np.float64)
        qx, qy = np.broadcast_arrays(qx, qy)
        return self.in_fixed_wrap(qx, qy).reshape(qx.shape)

    def chambers_at(self, x_m: ArrayLike, y_m: ArrayLike, crank_rad: float) -> list[str | None]:
        """:meth:`chamber_at` for several fixed-frame points (m) at one crank angle (rad)."""
        from matplotlib.path import Path

        xs = np.atleast_1d(np.asarray(x_m, dtype=np.float64))
        ys = np.atleast_1d(np.asarray(y_m, dtype=np.float64))
        covered = self.in_fixed_wrap(xs, ys) | self.in_orbiting_wrap(xs, ys, crank_rad)
        out: list[str | None] = [None if c else "sa" for c in covered]
        todo = ~covered
        if todo.any():
            pts = np.column_stack([xs, ys])
            for name, poly in self.chamber_outlines(crank_rad, 0.01).items():
                inside = np.asarray(Path(poly).contains_points(pts), dtype=bool) & todo
                for i in np.flatnonzero(inside):
                    out[i] = name
                todo &= ~inside
                if not todo.any():
                    break
        return out

    def chamber_at(self, x_m: float, y_m: float, crank_rad: float) -> str | None:
        """Name of the chamber over the fixed-frame point (m) at a crank angle (rad); None under a wrap.

        Points outside every chamber and wrap are in the suction plenum ``"sa"``.
        """
        return self.chambers_at([x_m], [y_m], crank_rad)[0]


def geometry_of(d: Design | WrapGeometry) -> ScrollGeometry:
    """A (cached) :class:`ScrollGeometry` for a design or wrap."""
    w = _wrap_of(d)
    g = _CACHE.get(w)
    if g is None:
        g = _CACHE[w] = ScrollGeometry(w)
    return g


_CACHE: dict[Any, ScrollGeometry] = {}
