"""The design configuration: typed, immutable parameter objects in SI units, and their loader.

A design file (YAML) describes one compressor: the involute wraps, the orbiter's mass
properties (given, or computed from the geometry and a density), the backchamber seals, the
contact geometry and clearances, gravity, instrumentation positions and solver settings. See
``config/reference_compressor.yaml`` for a commented example and ``docs/model.md`` for frames.

Every field is checked; a bad one raises :class:`orbiter_ros.errors.DesignError` naming the
field (dotted path, e.g. ``seals[1].stiffness_N_per_m2``) and the reason.

Frames: the fixed (inertial) frame has its origin on the shaft axis, ``+z`` along the shaft
towards the fixed scroll. The orbiter frame has its origin ``O_o`` at the centre of the baseplate
bottom surface and axes parallel to the fixed frame (paper §2.1).
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orbiter_ros.errors import DesignError, not_text, yaml_error_text

IN_TO_M = 0.0254


_FLOAT_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _yaml_number(v: Any) -> Any:
    """PyYAML (YAML 1.1) reads ``6.0e6`` as a string; accept such plain numeric strings."""
    if isinstance(v, str) and _FLOAT_RE.match(v.strip()):
        return float(v)
    return v


# --------------------------------------------------------------------------------------------
# A small strict reader: every key is consumed or reported as unknown.
# --------------------------------------------------------------------------------------------
class _Section:
    """Strict view of one mapping of the YAML file with a dotted path for error messages."""

    def __init__(self, data: Any, path: str, source: str | None) -> None:
        if not isinstance(data, Mapping):
            raise DesignError(path or "<root>", f"must be a mapping, got {type(data).__name__}", source)
        self.data = dict(data)
        self.path = path
        self.source = source
        self.used: set[str] = set()

    def _p(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def err(self, key: str, reason: str) -> DesignError:
        return DesignError(self._p(key), reason, self.source)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ..., /) -> Any:
        if key not in self.data:
            if default is ...:
                raise self.err(key, "missing (required)")
            return default
        self.used.add(key)
        return self.data[key]

    def number(self, key: str, default: float | None = None, *, positive: bool = False,
               nonneg: bool = False, lo: float | None = None, hi: float | None = None) -> float:
        v = _yaml_number(self.raw(key, ... if default is None else default))
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, f"must be a number in SI units, got {v!r}")
        x = float(v)
        if not math.isfinite(x):
            raise self.err(key, f"must be finite, got {v!r}")
        if positive and x <= 0:
            raise self.err(key, f"must be > 0, got {x:g}")
        if nonneg and x < 0:
            raise self.err(key, f"must be >= 0, got {x:g}")
        if lo is not None and x < lo:
            raise self.err(key, f"must be >= {lo:g}, got {x:g}")
        if hi is not None and x > hi:
            raise self.err(key, f"must be <= {hi:g}, got {x:g}")
        return x

    def integer(self, key: str, default: int | None = None, *, lo: int = 1, hi: int = 100_000) -> int:
        v = self.raw(key, ... if default is None else default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.err(key, f"must be an integer, got {v!r}")
        if not lo <= v <= hi:
            raise self.err(key, f"must be in [{lo}, {hi}], got {v}")
        return int(v)

    def boolean(self, key: str, default: bool) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise self.err(key, f"must be true or false, got {v!r}")
        return v

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key, ... if default is None else default)
        if not isinstance(v, str):
            raise self.err(key, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.err(key, f"must be one of {', '.join(choices)}; got {v!r}")
        return v

    def vector(self, key: str, n: int, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        v = self.raw(key, ... if default is None else list(default))
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.err(key, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for i, e in enumerate(v):
            e = _yaml_number(e)
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(float(e)):
                raise DesignError(f"{self._p(key)}[{i}]", f"must be a finite number, got {e!r}", self.source)
            out.append(float(e))
        return tuple(out)

    def section(self, key: str, default: Any = ...) -> _Section:
        return _Section(self.raw(key, default), self._p(key), self.source)

    def sections(self, key: str, default: Any = ...) -> Iterator[_Section]:
        v = self.raw(key, default)
        if not isinstance(v, list):
            raise self.err(key, f"must be a list, got {type(v).__name__}")
        for i, e in enumerate(v):
            yield _Section(e, f"{self._p(key)}[{i}]", self.source)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.err(unknown[0], "unknown key (check spelling and units suffix)")


# --------------------------------------------------------------------------------------------
# Parameter objects
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WrapGeometry:
    """Involute wrap geometry (Bell et al. 2014 convention); angles in rad, lengths in m.

    Symmetric wraps: the orbiting and fixed scrolls share these parameters.
    """

    r_b_m: float
    phi_i0_rad: float
    phi_is_rad: float
    phi_ie_rad: float
    phi_o0_rad: float
    phi_os_rad: float
    height_m: float

    @property
    def thickness_m(self) -> float:
        """Wrap thickness ``t = r_b (phi_i0 - phi_o0)``."""
        return self.r_b_m * (self.phi_i0_rad - self.phi_o0_rad)

    @property
    def r_o_m(self) -> float:
        """Orbiting radius ``r_o = pi r_b - t``."""
        return math.pi * self.r_b_m - self.thickness_m

    @staticmethod
    def read(s: _Section) -> WrapGeometry:
        g = WrapGeometry(
            r_b_m=s.number("base_circle_radius_m", positive=True),
            phi_i0_rad=s.number("phi_i0_rad"),
            phi_is_rad=s.number("phi_is_rad"),
            phi_ie_rad=s.number("phi_ie_rad"),
            phi_o0_rad=s.number("phi_o0_rad"),
            phi_os_rad=s.number("phi_os_rad"),
            height_m=s.number("height_m", positive=True),
        )
        s.done()
        if g.phi_i0_rad <= g.phi_o0_rad:
            raise s.err("phi_o0_rad", f"inconsistent involute angles: phi_i0 ({g.phi_i0_rad:g}) must exceed "
                        f"phi_o0 ({g.phi_o0_rad:g}) for a positive wrap thickness")
        if g.r_o_m <= 0:
            raise s.err("phi_o0_rad", f"inconsistent involute angles: orbiting radius pi*r_b - t = "
                        f"{g.r_o_m:g} m must be > 0 (wrap too thick for its base circle)")
        if g.phi_is_rad < g.phi_i0_rad:
            raise s.err("phi_is_rad", f"inconsistent involute angles: phi_is ({g.phi_is_rad:g}) must be >= "
                        f"phi_i0 ({g.phi_i0_rad:g})")
        if g.phi_os_rad < g.phi_o0_rad:
            raise s.err("phi_os_rad", f"inconsistent involute angles: phi_os ({g.phi_os_rad:g}) must be >= "
                        f"phi_o0 ({g.phi_o0_rad:g})")
        if not g.phi_os_rad <= g.phi_is_rad <= g.phi_os_rad + math.pi:
            raise s.err("phi_is_rad", f"inconsistent involute angles: the inner-end closure needs phi_os <= phi_is "
                        f"<= phi_os + pi; got phi_is = {g.phi_is_rad:g}, phi_os = {g.phi_os_rad:g}")
        if g.phi_ie_rad < g.phi_is_rad + 3 * math.pi:
            raise s.err("phi_ie_rad", f"inconsistent involute angles: phi_ie ({g.phi_ie_rad:g}) must exceed "
                        f"phi_is + 3*pi ({g.phi_is_rad + 3 * math.pi:g}) for at least one compression pair")
        return g


@dataclass(frozen=True)
class OrbiterBody:
    """Orbiter dimensions (m): baseplate and hub. ``O_o`` is the baseplate bottom centre."""

    baseplate_radius_m: float
    baseplate_thickness_m: float
    hub_outer_radius_m: float
    hub_inner_radius_m: float
    hub_length_m: float
    density_kg_m3: float | None

    @staticmethod
    def read(s: _Section) -> OrbiterBody:
        b = OrbiterBody(
            baseplate_radius_m=s.number("baseplate_radius_m", positive=True),
            baseplate_thickness_m=s.number("baseplate_thickness_m", positive=True),
            hub_outer_radius_m=s.number("hub_outer_radius_m", positive=True),
            hub_inner_radius_m=s.number("hub_inner_radius_m", nonneg=True),
            hub_length_m=s.number("hub_length_m", positive=True),
            density_kg_m3=s.number("density_kg_m3", positive=True) if s.has("density_kg_m3") else None,
        )
        if b.hub_inner_radius_m >= b.hub_outer_radius_m:
            raise s.err("hub_inner_radius_m", "must be smaller than hub_outer_radius_m")
        if b.hub_outer_radius_m >= b.baseplate_radius_m:
            raise s.err("hub_outer_radius_m", "must be smaller than baseplate_radius_m")
        return b


@dataclass(frozen=True)
class MassProperties:
    """Mass (kg), CG ``(e_cx, e_cy, e_cz)`` (m) and inertia (kg m^2) about ``O_o``.

    ``I_xx = ∫(y²+z²) dm``, ``I_yy = ∫(x²+z²) dm``, ``I_xy = ∫ x y dm`` (note the sign convention:
    the kinetic energy contains ``-I_xy θx' θy'``; see docs/model.md).
    """

    m_kg: float
    e_cx_m: float
    e_cy_m: float
    e_cz_m: float
    I_xx_kgm2: float
    I_yy_kgm2: float
    I_xy_kgm2: float
    source: str = "given"

    @staticmethod
    def read(s: _Section) -> MassProperties:
        cg = s.vector("cg_m", 3)
        inert = s.section("inertia_kgm2")
        mp = MassProperties(
            m_kg=s.number("mass_kg", positive=True),
            e_cx_m=cg[0], e_cy_m=cg[1], e_cz_m=cg[2],
            I_xx_kgm2=inert.number("I_xx", positive=True),
            I_yy_kgm2=inert.number("I_yy", positive=True),
            I_xy_kgm2=inert.number("I_xy"),
        )
        inert.done()
        s.done()
        return mp


@dataclass(frozen=True)
class Seal:
    """One backchamber seal ring centred on ``O_o``: radius (m), stiffness and damping per unit length."""

    r_m: float
    k_N_per_m2: float
    c_Ns_per_m2: float

    @staticmethod
    def read(s: _Section) -> Seal:
        seal = Seal(
            r_m=s.number("radius_m", positive=True),
            k_N_per_m2=s.number("stiffness_N_per_m2", positive=True),
            c_Ns_per_m2=s.number("damping_Ns_per_m2", nonneg=True),
        )
        s.done()
        return seal


@dataclass(frozen=True)
class TipContact:
    """Wrap tip / base axial contact (λ1) inputs: wrap-height contours and thermal growth (m).

    Heights are measured relative to the fixed scroll's thrust-pad height ``h_tsp``; a *relief*
    is how far a wrap tip's cold height lies below it. Both reliefs and the thermal growth vary
    linearly in involute angle from the inner (``phi_is``) to the outer (``phi_ie``) end.
    """

    samples_per_turn: int
    orbiting_relief_inner_m: float
    orbiting_relief_outer_m: float
    fixed_relief_inner_m: float
    fixed_relief_outer_m: float
    thermal_growth_inner_m: float
    thermal_growth_outer_m: float

    @staticmethod
    def read(s: _Section) -> TipContact:
        t = TipContact(
            samples_per_turn=s.integer("samples_per_turn", 8, lo=1, hi=360),
            orbiting_relief_inner_m=s.number("orbiting_relief_inner_m", nonneg=True),
            orbiting_relief_outer_m=s.number("orbiting_relief_outer_m", nonneg=True),
            fixed_relief_inner_m=s.number("fixed_relief_inner_m", nonneg=True),
            fixed_relief_outer_m=s.number("fixed_relief_outer_m", nonneg=True),
            thermal_growth_inner_m=s.number("thermal_growth_inner_m", nonneg=True),
            thermal_growth_outer_m=s.number("thermal_growth_outer_m", nonneg=True),
        )
        s.done()
        return t


@dataclass(frozen=True)
class RingContact:
    """A ring of contact points (thrust surface λ6, crank case λ7, hub bearing λ8).

    ``radius_m`` is the ring radius on the orbiter, ``points`` how many points discretise it and
    ``clearance_m`` the static clearance (m) at ``q = 0``.
    """

    radius_m: float
    points: int
    clearance_m: float

    @staticmethod
    def read(s: _Section) -> RingContact:
        r = RingContact(
            radius_m=s.number("radius_m", positive=True),
            points=s.integer("points", 12, lo=3, hi=720),
            clearance_m=s.number("clearance_m", nonneg=True),
        )
        s.done()
        return r


@dataclass(frozen=True)
class FlankContact:
    """Wrap-flank radial contacts (λ2–λ5): radial clearance (m) at the wrap tips, per flank family."""

    clearance_m: float

    @staticmethod
    def read(s: _Section) -> FlankContact:
        f = FlankContact(clearance_m=s.number("clearance_m", nonneg=True))
        s.done()
        return f


@dataclass(frozen=True)
class Contacts:
    """All contact-constraint inputs (paper §2.2–2.3)."""

    tip: TipContact
    flank: FlankContact
    thrust: RingContact
    crank_case: RingContact
    hub: RingContact

    @staticmethod
    def read(s: _Section) -> Contacts:
        c = Contacts(
            tip=TipContact.read(s.section("tip")),
            flank=FlankContact.read(s.section("flank")),
            thrust=RingContact.read(s.section("thrust")),
            crank_case=RingContact.read(s.section("crank_case")),
            hub=RingContact.read(s.section("hub")),
        )
        s.done()
        return c


@dataclass(frozen=True)
class SensorPosition:
    """A named sensor at ``(x_m, y_m)`` in the fixed-scroll frame."""

    name: str
    x_m: float
    y_m: float

    @staticmethod
    def read(s: _Section) -> SensorPosition:
        p = SensorPosition(name=s.string("name"), x_m=s.number("x_m"), y_m=s.number("y_m"))
        s.done()
        return p


@dataclass(frozen=True)
class Instrumentation:
    """Pressure transducers in the fixed scroll and proximity probes under the baseplate."""

    transducers: tuple[SensorPosition, ...] = ()
    probes: tuple[SensorPosition, ...] = ()

    @staticmethod
    def read(s: _Section) -> Instrumentation:
        tr = tuple(SensorPosition.read(e) for e in s.sections("transducers", []))
        pr = tuple(SensorPosition.read(e) for e in s.sections("probes", []))
        s.done()
        for kind, items in (("transducers", tr), ("probes", pr)):
            names = [p.name for p in items]
            dup = {n for n in names if names.count(n) > 1}
            if dup:
                raise s.err(kind, f"duplicate sensor name {sorted(dup)[0]!r}")
        if pr and len(pr) < 3:
            raise s.err("probes", f"at least 3 proximity probes are needed to reconstruct z_o, θx, θy; got {len(pr)}")
        return Instrumentation(transducers=tr, probes=pr)


@dataclass(frozen=True)
class GasLoadDesign:
    """Which pressure acts on the baseplate bottom outside the backchamber annuli (docs/model.md, gas loads).

    ``inside_inner_seal``: ``discharge``, ``suction`` or ``backchamber`` (``None``: ``backchamber``
    with one seal, else ``discharge``); ``outside_outer_seal``: ``suction`` (low-side shell) or
    ``discharge``/``backchamber``.
    """

    inside_inner_seal: str | None = None
    outside_outer_seal: str = "suction"

    @staticmethod
    def read(s: _Section) -> GasLoadDesign:
        ch = ("discharge", "suction", "backchamber")
        gl = GasLoadDesign(
            inside_inner_seal=s.string("inside_inner_seal", choices=ch) if s.has("inside_inner_seal") else None,
            outside_outer_seal=s.string("outside_outer_seal", "suction", choices=ch),
        )
        s.done()
        return gl


@dataclass(frozen=True)
class SolverSettings:
    """Time-integration settings: scheme, nominal step in crank degrees, hard bound in seconds, impact location
    (split a step at a contact family's closing time: second-order impacts, 25-35 % more solver time on the bags)."""

    scheme: str = "stabilised"
    step_deg: float = 1.0
    max_step_s: float = 1.0e-4
    penetration_tol_m: float = 1.0e-9
    locate_impacts: bool = True

    @staticmethod
    def read(s: _Section) -> SolverSettings:
        st = SolverSettings(
            scheme=s.string("scheme", "stabilised", choices=("stabilised", "paper")),
            step_deg=s.number("step_deg", 1.0, positive=True, hi=10.0),
            max_step_s=s.number("max_step_s", 1.0e-4, positive=True, hi=1e-2),
            penetration_tol_m=s.number("penetration_tol_m", 1.0e-9, positive=True),
            locate_impacts=s.boolean("locate_impacts", True),
        )
        s.done()
        return st


@dataclass(frozen=True)
class Design:
    """A complete, validated compressor design in SI units."""

    name: str
    description: str
    wrap: WrapGeometry
    body: OrbiterBody
    mass: MassProperties
    seals: tuple[Seal, ...]
    contacts: Contacts
    gravity_m_s2: tuple[float, float, float]
    shaft_speed_hz: float
    instrumentation: Instrumentation = field(default_factory=Instrumentation)
    solver: SolverSettings = field(default_factory=SolverSettings)
    source: str | None = None
    gas_loads: GasLoadDesign = field(default_factory=GasLoadDesign)
    overrides: tuple[str, ...] = ()
    """The ``FIELD=VALUE`` overrides (``--set``) applied to the file ``source`` names, in order."""

    @property
    def with_overrides(self) -> str:
        """``""`` or `` with --set FIELD=VALUE ...``: for the messages that name the design."""
        return f" with{set_flags(self.overrides)}" if self.overrides else ""

    def with_mass(self, mass: MassProperties) -> Design:
        """A copy with other mass properties (validated again)."""
        d = replace(self, mass=mass)
        check_mass_matrix(d)
        return d


# --------------------------------------------------------------------------------------------
# Mass properties from geometry
# --------------------------------------------------------------------------------------------
def _polygon_moments(xy: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Area and ∫x, ∫y, ∫x², ∫y², ∫xy dA of a simple polygon (Green's theorem, either orientation)."""
    x, y = xy[:, 0], xy[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    a = cr.sum() / 2
    sx = ((x + x1) * cr).sum() / 6
    sy = ((y + y1) * cr).sum() / 6
    sxx = ((x * x + x * x1 + x1 * x1) * cr).sum() / 12
    syy = ((y * y + y * y1 + y1 * y1) * cr).sum() / 12
    sxy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * cr).sum() / 24
    sgn = 1.0 if a >= 0 else -1.0
    return sgn * a, sgn * sx, sgn * sy, sgn * sxx, sgn * syy, sgn * sxy


def mass_properties_from_geometry(wrap: WrapGeometry, body: OrbiterBody, density_kg_m3: float) -> MassProperties:
    """Mass properties about ``O_o`` of baseplate disc + hub tube + extruded involute wrap.

    Baseplate: ``0 <= z <= t_bp``; wrap: ``t_bp <= z <= t_bp + h`` (cross-section from the
    involutes, orbiting scroll's own frame); hub: ``-l_hub <= z <= 0``. Closed forms for the
    disc and tube, Green's theorem on the wrap polygon.
    """
    from orbiter_ros.model.involute import wrap_outline_xy

    rho = density_kg_m3
    R, tb = body.baseplate_radius_m, body.baseplate_thickness_m
    ro_h, ri_h, lh = body.hub_outer_radius_m, body.hub_inner_radius_m, body.hub_length_m
    h = wrap.height_m

    # Orbiting wrap cross-section: the fixed wrap rotated by pi (x, y) -> (-x, -y).
    xy = -wrap_outline_xy(wrap.r_b_m, wrap.phi_i0_rad, wrap.phi_is_rad, wrap.phi_ie_rad,
                          wrap.phi_o0_rad, wrap.phi_os_rad)
    a, sx, sy, sxx, syy, sxy = _polygon_moments(xy)

    def zint(z0: float, z1: float) -> tuple[float, float, float]:
        return z1 - z0, (z1**2 - z0**2) / 2, (z1**3 - z0**3) / 3

    parts = []
    # disc: ∫x²dA = ∫y²dA = πR⁴/4
    L, Z1, Z2 = zint(0.0, tb)
    A = math.pi * R**2
    parts.append((rho * A * L, 0.0, 0.0, rho * A * Z1, rho * math.pi * R**4 / 4 * L, rho * math.pi * R**4 / 4 * L,
                  0.0, rho * A * Z2))
    # hub tube
    L, Z1, Z2 = zint(-lh, 0.0)
    A = math.pi * (ro_h**2 - ri_h**2)
    J = math.pi * (ro_h**4 - ri_h**4) / 4
    parts.append((rho * A * L, 0.0, 0.0, rho * A * Z1, rho * J * L, rho * J * L, 0.0, rho * A * Z2))
    # wrap
    L, Z1, Z2 = zint(tb, tb + h)
    parts.append((rho * a * L, rho * sx * L, rho * sy * L, rho * a * Z1, rho * sxx * L, rho * syy * L,
                  rho * sxy * L, rho * a * Z2))
    m = sum(p[0] for p in parts)
    mx = sum(p[1] for p in parts)
    my = sum(p[2] for p in parts)
    mz = sum(p[3] for p in parts)
    ixx_x2 = sum(p[4] for p in parts)  # ∫x² dm
    iyy_y2 = sum(p[5] for p in parts)  # ∫y² dm
    ixy = sum(p[6] for p in parts)
    iz2 = sum(p[7] for p in parts)  # ∫z² dm
    return MassProperties(
        m_kg=float(m), e_cx_m=float(mx / m), e_cy_m=float(my / m), e_cz_m=float(mz / m),
        I_xx_kgm2=float(iyy_y2 + iz2), I_yy_kgm2=float(ixx_x2 + iz2), I_xy_kgm2=float(ixy), source="geometry",
    )


def check_mass_matrix(d: Design) -> None:
    """Raise if the 3x3 mass matrix (paper eq. 7, corrected signs) is not positive definite."""
    mp = d.mass
    M = np.array([[mp.m_kg, mp.m_kg * mp.e_cy_m, -mp.m_kg * mp.e_cx_m],
                  [mp.m_kg * mp.e_cy_m, mp.I_xx_kgm2, -mp.I_xy_kgm2],
                  [-mp.m_kg * mp.e_cx_m, -mp.I_xy_kgm2, mp.I_yy_kgm2]])
    ev = np.linalg.eigvalsh(M)
    if ev[0] <= 1e-12 * max(abs(ev[-1]), 1e-30):
        raise DesignError("orbiter.mass_properties",
                          f"mass matrix is not positive definite (eigenvalues {', '.join(f'{e:.4g}' for e in ev)}): "
                          "check I_xx, I_yy, I_xy against mass and CG", d.source)


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------
def design_from_mapping(data: Any, source: str | None = None) -> Design:
    """Validate a parsed YAML mapping and build a :class:`Design` (raises DesignError)."""
    root = _Section(data, "", source)
    name = root.string("name")
    description = root.string("description", "")
    wrap = WrapGeometry.read(root.section("wrap"))
    orb = root.section("orbiter")
    body = OrbiterBody.read(orb)
    if orb.has("mass_properties"):
        mass = MassProperties.read(orb.section("mass_properties"))
    elif body.density_kg_m3 is not None:
        mass = mass_properties_from_geometry(wrap, body, body.density_kg_m3)
    else:
        raise orb.err("mass_properties", "missing: give mass_properties, or density_kg_m3 to compute them "
                      "from the geometry")
    orb.done()
    seals = tuple(Seal.read(s) for s in root.sections("seals"))
    if not 1 <= len(seals) <= 3:
        raise root.err("seals", f"the paper's model has 1-3 backchamber seals; got {len(seals)}")
    contacts = Contacts.read(root.section("contacts"))
    grav = root.section("gravity")
    g = grav.vector("acceleration_m_s2", 3)
    grav.done()
    op = root.section("operating")
    speed = op.number("shaft_speed_hz", positive=True, hi=1000.0)
    op.done()
    instr = Instrumentation.read(root.section("instrumentation", {}))
    solver = SolverSettings.read(root.section("solver", {}))
    gas_loads = GasLoadDesign.read(root.section("gas_loads", {}))
    root.done()
    for i, s in enumerate(seals):
        if s.r_m >= body.baseplate_radius_m:
            raise DesignError(f"seals[{i}].radius_m", f"{s.r_m:g} m lies outside the baseplate "
                              f"(radius {body.baseplate_radius_m:g} m)", source)
    d = Design(name=name, description=description, wrap=wrap, body=body, mass=mass, seals=seals,
               contacts=contacts, gravity_m_s2=(g[0], g[1], g[2]), shaft_speed_hz=speed,
               instrumentation=instr, solver=solver, source=source, gas_loads=gas_loads)
    check_mass_matrix(d)
    return d


_FIELD_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def set_flags(overrides: Sequence[str]) -> str:
    """`` --set FIELD=VALUE`` for each override, as the messages that name a design repeat them."""
    return "".join(f" --set {o}" for o in overrides)


def parse_override(text: str) -> tuple[str, list[str | int], Any]:
    """``FIELD=VALUE`` (``--set``) into the field's dotted path, its steps (names and list indices) and the value,
    read as YAML (a number, a list, ...).

    FIELD is the path the design's error messages give: ``contacts.flank.clearance_m``,
    ``seals[0].stiffness_N_per_m2`` (steps ``seals, 0, stiffness_N_per_m2``), ``instrumentation.probes[2].x_m``.
    """
    field_, eq, value = text.partition("=")
    field_ = field_.strip()
    if not eq or not field_:
        raise DesignError(field_ or "<--set>", f"--set {text!r}: expected FIELD=VALUE, e.g. "
                          "contacts.crank_case.clearance_m=40e-6 or seals[0].stiffness_N_per_m2=8e6")
    steps: list[str | int] = []
    for part in field_.split("."):
        m = _FIELD_PART.match(part)
        if m is None:
            raise DesignError(field_, f"--set {text!r}: not a field path (names joined by '.', list items as [i], "
                              "e.g. seals[0].radius_m)")
        steps.append(m.group(1))
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    try:
        v = yaml.safe_load(value)
    except yaml.YAMLError as e:
        raise DesignError(field_, f"--set {text!r}: the value is not valid YAML: {yaml_error_text(e)}") from None
    return field_, steps, _yaml_number(v)


def apply_overrides(data: Any, overrides: Sequence[str], source: str | None = None) -> Any:
    """A copy of the parsed design mapping ``data`` with the ``FIELD=VALUE`` overrides (``--set``) applied in order.

    A missing section on the way is created (the design's strict reader then rejects a name it does not know, so
    a misspelt field is an error naming it, as in a file); a list item must exist. Raises DesignError.
    """
    out = copy.deepcopy(data)
    if not isinstance(out, Mapping):
        raise DesignError("<root>", f"must be a mapping, got {type(out).__name__}", source)
    for text in overrides:
        _, steps, value = parse_override(text)
        cur: Any = out
        path = ""
        for k, step in enumerate(steps):
            last = k == len(steps) - 1
            if isinstance(step, int):
                if not isinstance(cur, list):
                    raise DesignError(path, f"--set {text!r}: '{path}' is not a list", source)
                if step >= len(cur):
                    raise DesignError(f"{path}[{step}]", f"--set {text!r}: '{path}' has {len(cur)} item(s) "
                                      f"(index from 0)", source)
                nxt_path = f"{path}[{step}]"
            else:
                if isinstance(cur, list):
                    raise DesignError(path, f"--set {text!r}: '{path}' is a list: name an item, e.g. {path}[0]."
                                      f"{'.'.join(str(x) for x in steps[k:])}", source)
                if not isinstance(cur, dict):
                    raise DesignError(path, f"--set {text!r}: '{path}' is a value, not a section", source)
                nxt_path = f"{path}.{step}" if path else step
                if not last and step not in cur:
                    cur[step] = {}
            if last:
                cur[step] = value
            else:
                cur = cur[step]
                path = nxt_path
    return out


def read_design_mapping(path: str | Path | None = None) -> tuple[Any, str]:
    """The parsed YAML of a design file and its path (``None``: the bundled reference design); raises DesignError."""
    p = Path(path) if path is not None else config_path("reference_compressor.yaml")
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise DesignError("<file>", f"cannot read design file: {e.strerror or e}", src) from None
    except UnicodeDecodeError as e:
        raise DesignError("<file>", f"cannot read design file: {not_text(e)}", src) from None
    try:
        return yaml.safe_load(text), src
    except yaml.YAMLError as e:
        raise DesignError("<file>", f"not valid YAML: {yaml_error_text(e)}", src) from None


def design_source(path: str | Path | None, overrides: Sequence[str] = ()) -> str:
    """How a design is named in messages: its file, and the ``--set`` overrides applied to it."""
    src = str(Path(path) if path is not None else config_path("reference_compressor.yaml"))
    return src + set_flags(overrides)


def design_yaml(path: str | Path | None, overrides: Sequence[str]) -> str:
    """The design file ``path`` with the ``overrides`` applied, as YAML text that :func:`load_design` reads back as
    the same design (for processes that take a design file, e.g. the ROS nodes' ``design_file``)."""
    data, src = read_design_mapping(path)
    data = apply_overrides(data, overrides, src)
    design_from_mapping(data, design_source(path, overrides))  # the same checks as load_design, before writing
    head = f"# written by orbiter: {design_source(path, overrides)}\n"
    return head + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)


def design_fingerprint(d: Design) -> str:
    """A short hash (12 hex digits) of the design's values, not of where they came from (its file, ``--set``): two
    processes whose designs have one fingerprint compute the same numbers (the node suite checks its nodes')."""
    import hashlib

    return hashlib.sha256(repr(replace(d, source=None, overrides=())).encode()).hexdigest()[:12]


def design_record(d: Design) -> dict[str, str]:
    """What a results bag keeps of the design it was computed with (``metadata.yaml``'s custom_data): its name,
    :func:`design_fingerprint` and where it came from (file and ``--set`` overrides)."""
    return {"design": d.name, "design_fingerprint": design_fingerprint(d),
            "design_source": f"{d.source or 'given'}{d.with_overrides}"}


def load_design(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Design:
    """Load and validate a design YAML file; ``None`` loads the bundled reference design.

    ``overrides``: ``FIELD=VALUE`` strings (the CLI's ``--set``, :func:`apply_overrides`) applied before the
    validation, so an overridden value is checked as one in the file would be.
    """
    data, src = read_design_mapping(path)
    if not overrides:
        return design_from_mapping(data, src)
    d = design_from_mapping(apply_overrides(data, overrides, src), design_source(path, overrides))
    return replace(d, source=src, overrides=tuple(overrides))


def config_path(name: str) -> Path:
    """Locate a bundled config file: the source tree (editable install), then the install share.

    Editable pip installs skip ``data_files``, so the source tree next to the package is tried
    first; then ``<prefix>/share/orbiter_ros/config`` (pip or colcon install).
    """
    import sys

    here = Path(__file__).resolve().parent.parent.parent / "config" / name
    candidates = [here, Path(sys.prefix) / "share" / "orbiter_ros" / "config" / name]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("orbiter_ros")) / "config" / name)
    except Exception:  # ament index not available or package not registered
        pass
    for c in candidates:
        if c.is_file():
            return c
    raise DesignError("<file>", f"bundled config {name!r} not found (looked in {', '.join(map(str, candidates))})")
