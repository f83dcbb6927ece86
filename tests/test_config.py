"""Config: configs/default.toml equals the built-in defaults; overrides; clear errors."""
import dataclasses
import tomllib
from pathlib import Path

import pytest

from fallrisk_jax.config import Config, flatten, load_config, parse_set
from fallrisk_jax.errors import InputError

DEFAULT = Path(__file__).resolve().parents[1] / "configs" / "default.toml"


def test_default_toml_matches_builtin_defaults():
    file_values = flatten(tomllib.loads(DEFAULT.read_text()))
    builtin = flatten(dataclasses.asdict(Config()))
    for k, v in file_values.items():
        assert k in builtin, f"{k} in default.toml is not a config key"
        assert builtin[k] == v, k
    documented = {k.split(".")[0] + "." + k.split(".")[1] for k in file_values}
    missing = {k for k in builtin if k not in documented and k != "wind.direction_deg"}
    assert not missing, f"keys missing from configs/default.toml: {sorted(missing)}"
    assert load_config(DEFAULT) == Config()


def test_overrides_and_errors():
    cfg = load_config(None, parse_set(["earthquake.pga_g=0.5", "wind.direction_deg=90",
                                       "physics.n_directions=32"]))
    assert cfg.earthquake.pga_g == 0.5 and cfg.wind.direction_deg == 90.0 and cfg.physics.n_directions == 32
    assert load_config(None, {"wind.direction_deg": "none"}).wind.direction_deg is None
    hash(cfg)  # static under jit
    for bad, needle in [({"wind.sped": 1}, "unknown config key"), ({"nope.x": 1}, "unknown config key"),
                        ({"earthquake.pga_g": "abc"}, "cannot use"), ({"physics.n_directions": 4}, ">= 8"),
                        ({"risk.indicator": "x"}, "ratio")]:
        with pytest.raises(InputError, match=needle):
            load_config(None, bad)
    with pytest.raises(InputError, match="expected key=value"):
        parse_set(["wind.speed_ms"])
