"""Issue 11 items 4 and 5 against the MuJoCo validator: a cup on a book at a table's edge in an earthquake; a
bottle at the back of a counter against a wall. Short Monte Carlo runs (one process, a few seconds each)."""
import pytest

pytest.importorskip("mujoco", reason="the validator needs the optional extra 'sim' (mujoco)")

import numpy as np  # noqa: E402

from fallrisk_jax.config import load_config  # noqa: E402
from fallrisk_jax.engine.params import init_params  # noqa: E402
from fallrisk_jax.engine.pipeline import score_batch, score_jit, stack_scenes  # noqa: E402
from fallrisk_jax.scene.device import build_scene, common_shapes, needed_shapes  # noqa: E402
from fallrisk_jax.scene.spec import parse_scene  # noqa: E402
from fallrisk_jax.validate.model import build_mjcf  # noqa: E402
from fallrisk_jax.validate.sim import SceneSim, parse_field, wilson  # noqa: E402

from .test_stacks import book_cup, counter_scene  # noqa: E402


def _trials(spec, field, n, seed=0):
    sim = SceneSim(spec, parse_field(field))
    assert not sim.undisturbed()[0].any()  # everything rests before the disturbance
    return np.array([sim.trial(s)[0] for s in np.random.SeedSequence(seed).spawn(n)])


@pytest.mark.slow
def test_cup_on_a_book_at_the_edge_falls_with_the_book():
    spec = parse_scene(book_cup())  # the book's COM 1 cm inside the table's edge, friction 0.4
    n = 40
    fell = _trials(spec, "earthquake_0.7g", n)
    book, cup = fell[:, 0], fell[:, 1]
    print(f"\nMC {n} trials: book {book.mean():.3f} {wilson(int(book.sum()), n)}, cup {cup.mean():.3f} "
          f"{wilson(int(cup.sum()), n)}, cup | book {cup[book].mean():.3f}")
    assert book.sum() >= 0.2 * n  # the book really goes in this quake
    assert cup.mean() >= book.mean()  # whenever the book went, the cup went (and it may go alone)
    assert cup[book].mean() >= 0.9
    cfg = load_config(overrides={"earthquake.pga_g": 0.7})
    out = score_jit(build_scene(spec, cfg), init_params(cfg), cfg, ("earthquake",))["earthquake"]
    p_book, p_cup, own_cup = (float(x) for x in (out.p_fall[0], out.p_fall[1], out.p_fall_own[1]))
    print(f"engine: book {p_book:.3f}, cup {p_cup:.3f} (own {own_cup:.4f})")
    # the stack carries the book's fall to the cup (alone, centred on the book, it would not fall)
    assert p_cup >= p_book * (1 - 1e-5) and p_cup > 10 * own_cup


@pytest.mark.slow
def test_a_wall_behind_the_counter_keeps_the_bottle_on_it():
    specs = {w: parse_scene(counter_scene(w)) for w in (True, False)}
    assert "wall_0" in build_mjcf(specs[True]) and "wall_0" not in build_mjcf(specs[False])
    n = 30
    sim = {w: _trials(s, "earthquake_0.5g", n)[:, 0].mean() for w, s in specs.items()}
    cfg = load_config(overrides={"earthquake.pga_g": 0.5})
    shapes = common_shapes([needed_shapes(s, cfg) for s in specs.values()])
    out = score_batch(stack_scenes([build_scene(specs[w], cfg, shapes) for w in (True, False)]),
                      init_params(cfg), cfg, ("earthquake",))["earthquake"]
    eng = {True: float(out.p_fall[0, 0]), False: float(out.p_fall[1, 0])}
    print(f"\nbottle at the counter's back: MC with wall {sim[True]:.3f} / without {sim[False]:.3f}; "
          f"engine {eng[True]:.3f} / {eng[False]:.3f}")
    assert sim[True] < 0.5 * sim[False]  # the simulated wall stops most of its falls
    assert eng[True] < 0.8 * eng[False]  # and the engine's blocked edge lowers its p_fall
