"""Integral sliding-mode law against a 1-D mass-spring plant simulated here."""
import math

import pytest

from logspiral_ros.control.smc import Gains, IntegralSmc, ModelTerms, TensionLimits, check_gains
from logspiral_ros.control.trajectory import quintic

MASS, STIFF, PRELOAD = 0.3, 200.0, 2.0   # kg, N/m, N: plant m x'' = T - (PRELOAD + STIFF x)


def linear_model(p: float) -> ModelTerms:
    return ModelTerms(tension=PRELOAD + STIFF * p, mass=MASS, dx_dp=1.0, d2x_dp2=0.0)


def simulate(ctrl: IntegralSmc, h: float, goal: float, seconds: float, substeps: int = 20,
             model_error: float = 1.0, delay: int = 0, move_time: float = 0.5):
    """Minimum-jerk reference 0 -> goal; semi-implicit Euler plant, feedback delay in samples."""
    x = v = 0.0
    history = [(x, v)] * (delay + 1)
    ref = quintic(0.0, move_time, 0.0, 0.0, 0.0, goal)
    out = []
    for k in range(int(seconds / h)):
        xm, vm = history[0]
        res = ctrl.update(h, *ref.sample(k * h), xm, vm)
        for _ in range(substeps):
            acc = (res.tension - (PRELOAD + STIFF * model_error * x)) / MASS
            v += acc * h / substeps
            x += v * h / substeps
        history = history[1:] + [(x, v)]
        out.append((x, v, res))
    return out


def test_reset_cancels_the_error_term_not_the_velocity():
    ctrl = IntegralSmc(linear_model)
    res = ctrl.update(1e-3, 0.05, 0.0, 0.0, 0.01, 0.2)
    assert res.sliding == pytest.approx(0.2, abs=1e-12)          # s(0) = de/dt
    assert res.error == pytest.approx(-0.04)
    assert ctrl.gains.ki * ctrl.integral == pytest.approx(
        -ctrl.gains.lam * -0.04 + ctrl.gains.ki * -0.04 * 1e-3)   # plus this step's e*h


def test_on_reference_output_is_the_model_term():
    ctrl = IntegralSmc(linear_model)
    res = ctrl.update(1e-3, 0.02, 0.1, 0.5, 0.02, 0.1)
    assert res.tension == pytest.approx(PRELOAD + STIFF * 0.02 + MASS * 0.5)
    assert res.equivalent == pytest.approx(res.tension)


def test_sign_more_tension_when_behind():
    ctrl = IntegralSmc(linear_model, implicit=False)
    ctrl.update(1e-3, 0.02, 0.0, 0.0, 0.02, 0.0)      # s = 0, integral 0
    behind = ctrl.update(1e-3, 0.021, 0.0, 0.0, 0.02, 0.0)
    ahead = IntegralSmc(linear_model, implicit=False)
    ahead.update(1e-3, 0.02, 0.0, 0.0, 0.02, 0.0)
    ahead_res = ahead.update(1e-3, 0.019, 0.0, 0.0, 0.02, 0.0)
    assert not (behind.saturated or ahead_res.saturated)
    assert behind.sliding < 0 < ahead_res.sliding
    assert behind.tension - behind.equivalent > 0 > ahead_res.tension - ahead_res.equivalent


def test_clamp_and_antiwindup():
    limits = TensionLimits(t_min=1.0, t_max=5.0)
    ctrl = IntegralSmc(linear_model, Gains(), limits)
    ctrl.update(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(100):
        res = ctrl.update(1e-3, 0.5, 0.0, 0.0, 0.0, 0.0)   # far behind: wants >> 5 N
        assert res.tension == 5.0 and res.saturated
    assert ctrl.integral == 0.0                          # frozen while clamped against it
    res = ctrl.update(1e-3, -0.5, 0.0, 0.0, 0.0, 0.0)
    assert res.tension == 1.0


def test_frozen_integral_does_not_move():
    ctrl = IntegralSmc(linear_model)
    ctrl.update(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0)
    ctrl.frozen = True
    before = ctrl.integral
    ctrl.update(1e-3, 0.01, 0.0, 0.0, 0.0, 0.0)
    assert ctrl.integral == before


def test_set_gains_keeps_s_continuous():
    ctrl = IntegralSmc(linear_model)
    ctrl.update(1e-3, 0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(50):
        ctrl.update(1e-3, 0.01, 0.0, 0.0, 0.0, 0.0)
    before = ctrl.gains.ki * ctrl.integral
    ctrl.set_gains(Gains(ki=5.0))
    assert ctrl.gains.ki * ctrl.integral == pytest.approx(before)


@pytest.mark.parametrize('h', [1e-3, 2e-3])
def test_converges_with_paper_gains_and_model_error(h):
    ctrl = IntegralSmc(linear_model, Gains(), TensionLimits(0.1, 100.0))
    out = simulate(ctrl, h, 0.03, 2.0, model_error=1.15)  # plant 15 % stiffer than the model
    after_end = [x for x, _, _ in out[int(1.5 / h):]]        # 1 s after the reference ended
    assert max(abs(x - 0.03) for x in after_end) < 1e-3
    assert max(x for x, _, _ in out) < 0.03 * 1.05


def _tension_spread(out, last):
    tensions = [res.tension for _, _, res in out[-last:]]
    return max(tensions) - min(tensions)


def test_explicit_sampling_chatters_where_implicit_does_not():
    # b*Ks/phi*h = (1/0.3)*200*h: 1.33 at h = 2 ms, beyond the explicit limit with a delay,
    # so the explicit law leaves the boundary layer and switches +-Ks (a relay limit cycle).
    h = 2e-3
    assert (1 / MASS) * 20.0 / 0.1 * h > 1.0
    limits = TensionLimits(0.0, 1e6)
    explicit = simulate(IntegralSmc(linear_model, limits=limits, implicit=False), h, 0.03, 1.5,
                        delay=1)
    implicit = simulate(IntegralSmc(linear_model, limits=limits, implicit=True), h, 0.03, 1.5,
                        delay=1)
    assert _tension_spread(explicit, 100) > 20.0            # about 2 Ks peak to peak
    assert _tension_spread(implicit, 100) < 0.05
    assert abs(implicit[-1][0] - 0.03) < 1e-3


def test_check_gains_names_the_bad_one():
    with pytest.raises(ValueError, match='phi'):
        check_gains(Gains(phi=0.0))
    with pytest.raises(ValueError, match='ks'):
        check_gains(Gains(ks=math.nan))
