"""Identification of the load terms the thesis does not print (erratum 3): J_t, d_k, and the
size of the magnet load d_magnet (erratum 6), from what the thesis does report.

Method (reproducible, `identify --from reported`):

1. d_k and the dead-zone from steady state. At a constant speed the model gives
   u = dz + omega / K with K = K_amp K_t T_rpm / ((d_m + d_k) R + K_t K_b) (eq. 2.16 at rest).
   The thesis reports the steady-state control band of its low-chatter laws on the unloaded
   rig (§5.1: SMC-sat, STA, PID-SOSMC at 1200 and 1800 rpm); the band mid-points are fitted by
   least squares for (dz, K), with dz >= 0 (a negative fit means no measurable dead-zone:
   refit through the origin). d_k follows from K.
2. J_t from the traditional SMC's chattering. With the printed gains (Table 5.1) the sign
   law's switching term is +-beta/g with g proportional to 1/J, and in the sampled loop the
   steady-state band of u grows monotonically with J. J_t is the value for which the
   simulated 1 kHz loop gives the reported band width 0.6 V (0.8-1.4 V at 1200 rpm, §5.1.1),
   found by bisection.
3. d_magnet: the thesis gives the magnet only as eta in [0, 1]. Its largest voltage seen at
   eta = 1 is the top of the SMC band at 1800 rpm, 2.2 V (§5.2.6); d_magnet is the damping for
   which holding 1800 rpm at eta = 1 takes exactly that voltage, i.e. the strongest load the
   rig demonstrably covered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from servo_fts.core.plant import RPM_PER_RAD_S, PMSParams

# (speed rpm, band low V, band high V) of the unloaded, low-chatter laws in §5.1.
REPORTED_STEADY_STATE: tuple[tuple[float, float, float], ...] = (
    (1200.0, 1.0, 1.2),  # SMC sat, 5.1.1
    (1800.0, 1.6, 1.7),  # SMC sat, 5.1.1
    (1200.0, 1.0, 1.15),  # STA, 5.1.2
    (1800.0, 1.6, 1.65),  # STA, 5.1.2
    (1200.0, 1.0, 1.16),  # PID-SOSMC, 5.1.3 (its 1800 rpm band is garbled, erratum 8)
)
REPORTED_SMC_SIGN_BAND_1200 = (0.8, 1.4)  # V, §5.1.1
REPORTED_MAX_VOLTAGE_ETA1_1800 = 2.2  # V, §5.2.6


@dataclass(frozen=True)
class Identification:
    J_t: float  # kg m^2
    d_k: float  # N m s/rad
    dead_zone: float  # V
    d_magnet: float  # N m s/rad
    dc_gain_rpm_per_volt: float
    band_width_fit: float  # V, the simulated SMC-sign band at the fitted J_t
    steady_state_rms: float  # V, residual of the steady-state fit

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def fit_steady_state(points: list[tuple[float, float]], params: PMSParams) -> tuple[float, float, float]:
    """(d_k, dead_zone, rms residual) from (speed rpm, voltage V) pairs at steady state."""
    w = np.array([p[0] for p in points], float)
    u = np.array([p[1] for p in points], float)
    if w.size < 1 or np.any(~np.isfinite(w)) or np.any(~np.isfinite(u)):
        raise ValueError("identify: need finite (speed, voltage) steady-state points")
    dz, inv_k = 0.0, float(np.dot(w, u) / np.dot(w, w))
    if w.size >= 2 and np.ptp(w) > 0:
        A = np.column_stack([np.ones_like(w), w])
        (dz_fit, inv_k_fit), *_ = np.linalg.lstsq(A, u, rcond=None)
        if dz_fit >= 0.0:
            dz, inv_k = float(dz_fit), float(inv_k_fit)
    if inv_k <= 0:
        raise ValueError("identify: steady-state points imply a non-positive gain")
    K = 1.0 / inv_k
    d_total = (params.K_amp * params.K_t * RPM_PER_RAD_S / K - params.K_t * params.K_b) / params.R
    d_k = d_total - params.d_m
    if d_k < 0:
        raise ValueError(f"identify: the points imply negative load friction d_k = {d_k:.3g} N m s/rad")
    rms = float(np.sqrt(np.mean((u - (dz + w * inv_k)) ** 2)))
    return d_k, dz, rms


def smc_sign_band_width(params: PMSParams, setpoint: float = 1200.0) -> float:
    """Steady-state band width (V) of the printed SMC-sign law on `params`, simulated at 1 kHz."""
    from servo_fts.core.gainsets import load_gain_set
    from servo_fts.core.metrics import metrics_of
    from servo_fts.core.scenario import Reference, Scenario
    from servo_fts.core.simulator import simulate

    gains = load_gain_set("thesis")["smc_sign"]
    res = simulate(Scenario(law="smc_sign", gains=gains, plant=params, reference=Reference.step(setpoint)))
    return metrics_of(res).band_width


def fit_inertia(params: PMSParams, target_width: float, lo: float = 1e-5, hi: float = 2e-3,
                iterations: int = 14) -> tuple[float, float]:
    """(J_t, simulated width): bisection on J_t so that the SMC-sign band matches target_width."""
    w_lo = smc_sign_band_width(replace(params, J_t=lo))
    w_hi = smc_sign_band_width(replace(params, J_t=hi))
    if not (w_lo <= target_width <= w_hi):
        raise ValueError(
            f"identify: band {target_width} V is outside [{w_lo:.3f}, {w_hi:.3f}] V for J_t in [{lo}, {hi}]"
        )
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        if smc_sign_band_width(replace(params, J_t=mid)) < target_width:
            lo = mid
        else:
            hi = mid
    J_t = math.sqrt(lo * hi)
    return J_t, smc_sign_band_width(replace(params, J_t=J_t))


def magnet_for(params: PMSParams, speed_rpm: float, voltage: float) -> float:
    """d_magnet such that holding `speed_rpm` at eta = 1 takes `voltage` (V) at steady state."""
    u_eff = voltage - params.dead_zone
    K = speed_rpm / u_eff
    d_total = (params.K_amp * params.K_t * RPM_PER_RAD_S / K - params.K_t * params.K_b) / params.R
    d_mag = d_total - params.d_m - params.d_k
    if d_mag < 0:
        raise ValueError("identify: that voltage holds the speed without any magnet load")
    return d_mag


def identify_from_reported(base: PMSParams | None = None) -> Identification:
    base = base or PMSParams()
    points = [(w, 0.5 * (lo + hi)) for w, lo, hi in REPORTED_STEADY_STATE]
    d_k, dz, rms = fit_steady_state(points, base)
    p = replace(base, d_k=d_k, dead_zone=dz)
    lo, hi = REPORTED_SMC_SIGN_BAND_1200
    J_t, width = fit_inertia(p, hi - lo)
    p = replace(p, J_t=J_t)
    d_mag = magnet_for(p, 1800.0, REPORTED_MAX_VOLTAGE_ETA1_1800)
    p = replace(p, d_magnet=d_mag)
    return Identification(J_t, d_k, dz, d_mag, p.dc_gain_rpm_per_volt(), width, rms)
