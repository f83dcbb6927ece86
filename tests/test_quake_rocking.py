"""The earthquake's closed forms against independent references: the rocking block's pulse response (scipy
ODE), the continuous pulse count (Rayleigh quantile midpoints), the lying cylinder's roll-off, and the
reference quake's derived constants (scripts/derive_quake_defaults.py)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fallrisk_jax.engine import fields as F
from fallrisk_jax.engine import physics as ph

from .helpers import cup, run, scene_dict

G = 9.81


def ode_ratio(a, d, h, T, rho2):
    """Integrate the linearised rocking block
    ``theta'' = (h (a sin(pi t / T) - a_c) + g R theta) / rho2`` from
    rest at uplift to the end of the pulse; kinetic energy plus the exact COM rise over the exact barrier."""
    ac, R = G * d / h, math.hypot(d, h)
    w = math.pi / T
    t0 = math.asin(ac / a) / w
    sol = solve_ivp(lambda t, y: [y[1], (h * (a * math.sin(w * t) - ac) + G * R * y[0]) / rho2], (t0, T),
                    [0.0, 0.0], rtol=1e-10, atol=1e-12)
    th, om = sol.y[0, -1], sol.y[1, -1]
    th = min(max(th, 0.0), math.atan2(d, h))
    return (0.5 * rho2 * om * om + G * (h * math.cos(th) + d * math.sin(th) - h)) / (G * (R - h))


def rho2_cyl(r, H):  # a solid upright cylinder about its base edge: I_O / m
    return (3 * r * r + H * H) / 12 + r * r + H * H / 4


# a slender bottle (r 3 cm, 30 cm), a vase, a mug, a book on edge; long and short pulses
CASES = [(4.9, 0.03, 0.15, 0.25, rho2_cyl(0.03, 0.3)), (4.9, 0.03, 0.15, 0.1, rho2_cyl(0.03, 0.3)),
         (6.9, 0.05, 0.19, 0.33, rho2_cyl(0.05, 0.38)), (9.0, 0.04, 0.05, 0.3, rho2_cyl(0.04, 0.1)),
         (3.0, 0.012, 0.13, 0.15, (0.024 ** 2 + 0.26 ** 2) / 3)]


@pytest.mark.parametrize("a,d,h,T,rho2", CASES)
def test_rocking_pulse_ratio_matches_the_integrated_rocking_block(a, d, h, T, rho2):
    f32 = jnp.float32
    got = float(ph.rocking_pulse_ratio(f32(a), f32(d), f32(h), f32(T), f32(rho2), G))
    assert got == pytest.approx(ode_ratio(a, d, h, T, rho2), rel=1e-3, abs=1e-6)


def test_rocking_pulse_ratio_limits_and_gradients():
    """Below uplift (a < g d / h) nothing; larger or longer pulses give more; a pulse that overturns the
    slender bottle (ratio > 1) at half the static threshold's excess where the excess-velocity energy alone
    stays below; the gradient is finite at the threshold."""
    f32 = jnp.float32
    d, h, rho2 = f32(0.03), f32(0.15), f32(rho2_cyl(0.03, 0.3))
    assert float(ph.rocking_pulse_ratio(f32(1.9), d, h, f32(0.2), rho2, G)) == 0.0
    r = [float(ph.rocking_pulse_ratio(f32(x), d, h, f32(0.2), rho2, G)) for x in (2.5, 3.0, 4.0, 6.0)]
    assert all(x < y for x, y in zip(r, r[1:], strict=False))
    r = [float(ph.rocking_pulse_ratio(f32(3.0), d, h, f32(t), rho2, G)) for t in (0.1, 0.2, 0.3)]
    assert all(x < y for x, y in zip(r, r[1:], strict=False))
    a, T = 3.5, 0.3
    dv = float(ph.pulse_excess_velocity(f32(a), f32(G * 0.2), f32(T)))
    kinetic = 0.5 * h * h / rho2 * dv * dv / (G * (math.hypot(0.03, 0.15) - 0.15))
    assert float(ph.rocking_pulse_ratio(f32(a), d, h, f32(T), rho2, G)) > 1.0 > float(kinetic)
    g = jax.grad(lambda x: ph.rocking_pulse_ratio(x, d, h, f32(0.2), rho2, G))(f32(G * 0.2))
    assert np.isfinite(float(g))


def test_pulse_amplitudes_are_rayleigh_quantile_midpoints_at_an_integer_count():
    """At n = 2 f T = 7 the amplitudes are the n quantile midpoints of the Rayleigh law over the largest; at
    n = 7.5 the eighth pulse counts by half; the count is differentiable in T."""
    f = jnp.asarray([1.75], jnp.float32)
    amp, count = F.pulse_amplitudes(f, jnp.float32(2.0), 5.0)
    ray = np.sqrt(-2 * np.log1p(-(np.arange(7) + 0.5) / 7))[::-1]
    np.testing.assert_allclose(np.asarray(amp[0, :7]), ray / ray[0], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(count[0, :8]), [1] * 7 + [0], atol=1e-6)
    _, count = F.pulse_amplitudes(f, jnp.float32(7.5 / 3.5), 5.0)
    assert float(count[0, 7]) == pytest.approx(0.5, abs=1e-5) and float(count[0, 8]) == 0.0
    g = jax.grad(lambda t: jnp.sum(F.pulse_amplitudes(f, t, 5.0)[1]))(jnp.float32(2.1))
    assert float(g) == pytest.approx(2 * 1.75, rel=1e-5)


def test_a_toppled_bottle_rolls_off_near_an_edge_not_from_the_middle():
    """Two slender bottles (r 3 cm, 30 cm tall: they topple at 0.7 g) on a 1.2 x 0.8 m table: one in the
    middle, 0.4 m from the long edges it would roll toward, one 4 cm from a long edge. Both topple about as
    often; the middle one stays on the table, the edge one leaves (a toppled bottle rolls ~5 cm: 2/3 x the
    Newmark displacement of the reference quake, whose ground displacement, 0.0427 s^2 x pga, is a third of
    the old records'; at 7 cm from the edge it leaves in 0.41)."""
    d = scene_dict([cup("middle", (0.0, 0.0), r=0.03, h=0.3), cup("edge", (0.0, 0.36), r=0.03, h=0.3)])
    r, *_ = run(d, ("earthquake",), {"earthquake.pga_g": 0.7})
    p_mid, p_edge = r["middle"]["earthquake"][0], r["edge"]["earthquake"][0]
    assert p_edge > 0.5 and p_mid < 0.25, (p_mid, p_edge)


def test_reference_quake_constants_match_the_derivation():
    """component_peak_share (median peak of one horizontal component over the magnitude's peak) is what
    scripts/derive_quake_defaults.py measures on the reference quake's definition; the envelope's
    energy-equivalent duration (int e^2 dt, 1.85 s) lies inside the fitted strong_motion_s's bounds, and the
    config's value inside them too."""
    import importlib.util
    from pathlib import Path

    from fallrisk_jax.config import load_config
    from fallrisk_jax.engine.params import BOUNDS

    path = Path(__file__).resolve().parent.parent / "scripts" / "derive_quake_defaults.py"
    spec = importlib.util.spec_from_file_location("derive_quake_defaults", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    t = np.arange(0, 3.0, 1e-4)
    q = load_config().earthquake
    lo, hi = BOUNDS["strong_motion_s"]
    energy = float(np.sum(mod.envelope(t) ** 2) * 1e-4)
    assert energy == pytest.approx(1.846, abs=0.005) and lo < energy < hi
    assert lo <= q.strong_s <= hi
    lo, hi = BOUNDS["pulse_freq_ratio"]
    assert lo <= q.pulse_freq_ratio <= hi
    rng = np.random.default_rng(1)
    shares = []
    for _ in range(120):
        x = mod.trace(rng, rng.uniform(1.5, 5.0))
        shares.append(np.max(np.abs(x[:, 0])) / np.max(np.linalg.norm(x, axis=1)))
    assert q.component_peak_share == pytest.approx(float(np.median(shares)), abs=0.03)
