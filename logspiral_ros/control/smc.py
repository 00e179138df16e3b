"""Integral sliding-mode control of the tip's position along the curl path (pure, no ROS).

Controlled scalar: p, the arc length (m) of the quasi-static tip path from the straight
pose. Error e = p - p_ref (m), sliding variable

    s = de/dt + lam * e + Ki * integral(e)        (m/s)

and the cable tension

    T = T_eq - Ks * sat(s / phi_eff),   clamped to [T_min, T_max].

The plant along the path, with x(p) the cable displacement and m_x the mass seen by the
cable: m_x * x'' = T - T_s(x), so p'' = (T - T_s - m_x x_pp pdot^2) / (m_x x_p) with
x_p = dx/dp, x_pp = d2x/dp2. Setting ds/dt = 0 gives the model-based equivalent term

    T_eq = T_s(p_ref) + m_x * (x_p * (a_ref - lam * de/dt - Ki * e) + x_pp * pdot^2).

More tension curls more, and e > 0 means the tip is ahead: hence the minus sign.

Discretisation: the switching term is sampled at period h. Explicitly sampled, the
boundary layer is a gain Ks/phi on s and the loop diverges once b*Ks/phi*h approaches 1
(b = 1/(m_x x_p), REFERENCE section 7). ``implicit=True`` (default) samples it the
implicit (backward-Euler) way: s_{k+1} = s_k - h b Ks sat(s_{k+1}/phi), solved for the
control, which is the same law with the layer widened to phi_eff = phi + h*b*Ks*(1 +
delay_steps). It equals the paper's law as h -> 0 and is stable for every h.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

GAIN_FIELDS = ('lam', 'ki', 'ks', 'phi')


@dataclasses.dataclass(frozen=True)
class Gains:
    lam: float = 20.0   # 1/s: proportional weight of e in s (ours; the paper gives Ki only)
    ki: float = 2.0     # 1/s^2: integral weight (paper)
    ks: float = 20.0    # N: switching gain (paper)
    phi: float = 0.1    # m/s: boundary layer (paper)


@dataclasses.dataclass(frozen=True)
class TensionLimits:
    t_min: float = 0.05  # N: keeps the cable taut; 0.05 N bends the tip joint ~3 deg
    t_max: float = 40.0  # N: 1.0 N*m on the 25 mm drum, below the GM6020's 1.2 N*m continuous

    def clamp(self, tension: float) -> float:
        return min(max(tension, self.t_min), self.t_max)


@dataclasses.dataclass(frozen=True)
class ModelTerms:
    """What the dynamics model says at one point p of the path."""

    tension: float   # N, quasi-static tension that holds the gripper at p
    mass: float      # kg, effective mass seen by the cable (motor J/r^2 + gripper)
    dx_dp: float     # cable displacement per path length (-)
    d2x_dp2: float   # 1/m


PathModel = Callable[[float], ModelTerms]


@dataclasses.dataclass(frozen=True)
class Output:
    tension: float        # N, commanded (clamped)
    tension_raw: float    # N, before clamping
    equivalent: float     # N, T_eq
    error: float          # m, e = p - p_ref
    error_rate: float     # m/s
    sliding: float        # m/s, s
    phi_eff: float        # m/s, boundary layer actually used
    saturated: bool       # the clamp was active


def sat(x: float) -> float:
    return min(max(x, -1.0), 1.0)


class IntegralSmc:
    """One controller instance; ``update`` once per control period."""

    def __init__(self, model: PathModel, gains: Gains = Gains(),
                 limits: TensionLimits = TensionLimits(), implicit: bool = True,
                 delay_steps: float = 1.0) -> None:
        self.model = model
        self.gains = gains
        self.limits = limits
        self.implicit = implicit
        self.delay_steps = delay_steps
        self.integral = 0.0
        self.frozen = False
        self._needs_reset = True

    def reset(self) -> None:
        """Re-initialise the integral at the next update: s = de/dt there (e enters at 0)."""
        self._needs_reset = True

    def set_gains(self, gains: Gains) -> None:
        """New gains keep s continuous: the integral is rescaled so Ki*integral is unchanged."""
        if gains.ki > 0.0 and self.gains.ki > 0.0:
            self.integral *= self.gains.ki / gains.ki
        self.gains = gains

    def boundary_layer(self, h: float, terms: ModelTerms) -> float:
        if not self.implicit:
            return self.gains.phi
        b = 1.0 / (terms.mass * terms.dx_dp)
        return self.gains.phi + h * b * self.gains.ks * (1.0 + self.delay_steps)

    def update(self, h: float, p_ref: float, v_ref: float, a_ref: float,
               p: float, v: float) -> Output:
        """One step: reference (p, v, a) and measured (p, v) along the path -> tension."""
        g = self.gains
        e, edot = p - p_ref, v - v_ref
        if self._needs_reset:
            # s(0) = de/dt: the integral cancels lam*e only. Cancelling de/dt too (s(0) = 0)
            # would store the measured velocity / Ki (0.5 s at the paper's Ki = 2; the plant
            # rings lightly after the start) as an offset lam*e = -Ki*integral that then
            # decays with the slow root ~ Ki/lam = 0.1/s: 0.3 mm of tip error after 1 s.
            self.integral = -(g.lam * e) / g.ki if g.ki > 0.0 else 0.0
            self._needs_reset = False
        s = edot + g.lam * e + g.ki * self.integral
        terms_ref = self.model(p_ref)
        terms = self.model(p)
        a_des = a_ref - g.lam * edot - g.ki * e
        t_eq = terms_ref.tension + terms.mass * (terms.dx_dp * a_des + terms.d2x_dp2 * v * v)
        phi_eff = self.boundary_layer(h, terms)
        raw = t_eq - g.ks * sat(s / phi_eff)
        tension = self.limits.clamp(raw)
        saturated = tension != raw
        # Conditional integration: hold the integral while the clamp works against it.
        winding_up = saturated and ((raw > tension) == (e < 0.0))
        if not (self.frozen or winding_up):
            self.integral += e * h
        return Output(tension, raw, t_eq, e, edot, s, phi_eff, saturated)


def check_gains(gains: Gains) -> None:
    """ValueError naming the first bad gain (used by tests and the node's own validation)."""
    for name in GAIN_FIELDS:
        value = getattr(gains, name)
        if not math.isfinite(value) or value < 0.0 or (name == 'phi' and value == 0.0):
            raise ValueError(f'{name}: must be finite and >= 0 (phi > 0), got {value!r}')
