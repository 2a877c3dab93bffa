"""Refrigerant states for the rig simulator's quasi-static compression model (CoolProp, pure core).

Suction and discharge levels come from saturation temperatures: the suction pressure is the
dew-point pressure at the evaporating temperature, the discharge pressure the dew-point pressure
at the condensing temperature (R410A is a near-azeotropic blend; CoolProp models it as a
pseudo-pure fluid, so bubble and dew pressures agree to < 0.5 %). The suction gas enters with a
superheat. Compression of a closed chamber is isentropic from the suction state
(``s = const``, ``ρ = ρ_suc V_0 / V``), tabulated once and interpolated, or polytropic
``p = p_suc (V_0/V)^n`` when an exponent is given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import CoolProp.CoolProp as CP  # noqa: N817 - CoolProp's documented alias
import numpy as np
from numpy.typing import ArrayLike, NDArray

from orbiter_ros.errors import InputDataError

FLUIDS = ("R410A", "R22", "R32", "R134a", "R290", "R407C")


def _check_fluid(fluid: str) -> None:
    if fluid not in FLUIDS:
        raise InputDataError(f"refrigerant {fluid!r} not supported; choose one of {', '.join(FLUIDS)}")


def critical_temperature_K(fluid: str) -> float:
    """Critical temperature (K) of ``fluid`` (CoolProp)."""
    _check_fluid(fluid)
    return float(CP.PropsSI("Tcrit", fluid))


def saturation_pressure_pa(fluid: str, T_K: float, quality: float = 1.0) -> float:
    """Saturation pressure (Pa) at temperature ``T_K``; ``quality`` 1 = dew point, 0 = bubble point."""
    _check_fluid(fluid)
    Tc = critical_temperature_K(fluid)
    Tmin = float(CP.PropsSI("Tmin", fluid))
    if not (math.isfinite(T_K) and Tmin < T_K < Tc):
        raise InputDataError(f"{fluid}: saturation temperature {T_K:g} K outside ({Tmin:.1f}, {Tc:.1f}) K")
    return float(CP.PropsSI("P", "T", T_K, "Q", quality, fluid))


@dataclass(frozen=True)
class GasState:
    """A single-phase refrigerant state: pressure (Pa), temperature (K), density (kg/m³), entropy (J/kg K)."""

    fluid: str
    p_pa: float
    T_K: float
    rho_kg_m3: float
    s_J_kgK: float


def suction_state(fluid: str, T_evap_K: float, superheat_K: float) -> GasState:
    """Suction gas: dew-point pressure at the evaporating temperature, ``T = T_dew + superheat``."""
    if not (math.isfinite(superheat_K) and superheat_K >= 0):
        raise InputDataError(f"superheat_K must be >= 0, got {superheat_K!r}")
    p = saturation_pressure_pa(fluid, T_evap_K, 1.0)
    T_dew = float(CP.PropsSI("T", "P", p, "Q", 1.0, fluid))
    T = T_dew + max(superheat_K, 1e-3)  # strictly superheated: single phase for the (p, T) inputs
    rho = float(CP.PropsSI("D", "P", p, "T", T, fluid))
    s = float(CP.PropsSI("S", "P", p, "T", T, fluid))
    return GasState(fluid, p, T, rho, s)


def discharge_pressure_pa(fluid: str, T_cond_K: float) -> float:
    """Discharge (condensing) pressure (Pa): dew-point pressure at the condensing temperature."""
    return saturation_pressure_pa(fluid, T_cond_K, 1.0)


class CompressionCurve:
    """Pressure (Pa) of a closed chamber vs its volume ratio ``V_0/V >= 1`` from the suction state.

    ``exponent=None``: isentropic with CoolProp (tabulated at ``n_table`` log-spaced ratios up to
    ``max_ratio`` and interpolated in log-log); otherwise polytropic ``p = p_suc (V_0/V)^n``.
    """

    def __init__(self, suction: GasState, *, exponent: float | None = None, max_ratio: float = 12.0,
                 n_table: int = 200) -> None:
        self.suction = suction
        self.exponent = exponent
        self.max_ratio = max_ratio
        if exponent is not None:
            if not (math.isfinite(exponent) and exponent >= 1.0):
                raise InputDataError(f"polytropic exponent must be >= 1, got {exponent!r}")
            self._lr = self._lp = np.zeros(0)
            return
        st = CP.AbstractState("HEOS", suction.fluid)
        ratios = np.exp(np.linspace(0.0, math.log(max_ratio), n_table))
        ps = np.empty(n_table)
        for i, r in enumerate(ratios):
            st.update(CP.DmassSmass_INPUTS, suction.rho_kg_m3 * r, suction.s_J_kgK)
            ps[i] = st.p()
        self._lr = np.log(ratios)
        self._lp = np.log(ps)

    def pressure_pa(self, volume_ratio: ArrayLike) -> NDArray[np.float64]:
        """Chamber pressure (Pa) at volume ratio ``V_0/V`` (array); ratios < 1 clip to suction."""
        r = np.maximum(np.asarray(volume_ratio, dtype=float), 1.0)
        if self.exponent is not None:
            return np.asarray(self.suction.p_pa * r**self.exponent, dtype=float)
        if np.any(r > self.max_ratio):
            raise InputDataError(f"volume ratio {float(np.max(r)):.3g} beyond the compression table "
                                 f"(max {self.max_ratio:g})")
        return np.exp(np.interp(np.log(r), self._lr, self._lp))

    def ratio_at_pressure(self, p_pa: float) -> float:
        """Volume ratio ``V_0/V`` at which the chamber reaches ``p_pa`` (inverse of :meth:`pressure_pa`)."""
        if p_pa <= self.suction.p_pa:
            return 1.0
        if self.exponent is not None:
            return float((p_pa / self.suction.p_pa) ** (1.0 / self.exponent))
        return float(np.exp(np.interp(math.log(p_pa), self._lp, self._lr)))
