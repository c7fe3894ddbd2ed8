"""Config loading: the paper's values, overrides, and one clear error per bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from satmpc_bench.config.models import Experiment, apply_overrides, load_config
from satmpc_bench.core.errors import ConfigError

from .conftest import CONFIGS


def test_paper_config_states_the_paper(paper_exp: Experiment) -> None:
    e = paper_exp
    assert e.system.name == "chen_allgower" and e.system.params == {"h": 0.1, "mu": 0.5}
    assert (e.constraints.x_min, e.constraints.x_max) == ([-2.0, -2.0], [2.0, 2.0])
    assert (e.constraints.u_min, e.constraints.u_max) == ([-0.5], [0.5])
    assert e.cost.Q == [[0.05, 0.0], [0.0, 0.05]] and e.cost.R == [[0.1]]
    assert e.cost.P == [[5.9353, 5.2774], [5.2774, 5.9353]] and e.cost.alpha == 0.0606
    assert e.horizon == 12 and e.sampling.n_samples == 5000
    assert e.disturbance.bound == [0.01, 0.01] and e.disturbance.samples == "saturated"
    assert e.parallel.jobs == 2 and e.solver.reference.tol == 1e-10 and e.saturation.tol == 1e-6


def test_overrides_take_precedence(paper_exp: Experiment) -> None:
    e = apply_overrides(paper_exp, samples=7, seed=3, jobs=1)
    assert (e.sampling.n_samples, e.sampling.seed, e.parallel.jobs) == (7, 3, 1)
    same = apply_overrides(paper_exp)
    assert same == paper_exp


def test_override_errors_name_the_field(paper_exp: Experiment) -> None:
    with pytest.raises(ConfigError, match=r"sampling\.n_samples"):
        apply_overrides(paper_exp, samples=0)


def _write(tmp_path: Path, data: Any) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _base() -> dict[str, Any]:
    return yaml.safe_load((CONFIGS / "paper.yaml").read_text())


def _set(d: dict[str, Any], dotted: str, value: Any) -> None:
    *path, last = dotted.split(".")
    for key in path:
        d = d[key]
    d[last] = value


BAD: list[tuple[str, Any, str]] = [
    ("horizonn", 12, r"horizonn: Extra inputs are not permitted"),
    ("sampling.n_sample", 5, r"sampling\.n_sample: Extra inputs are not permitted"),
    ("horizon", "twelve", r"horizon: Input should be a valid integer"),
    ("horizon", 0, r"horizon: Input should be greater than or equal to 1"),
    ("sampling.n_samples", 0, r"sampling\.n_samples: Input should be greater than or equal to 1"),
    ("parallel.jobs", 0, r"parallel: .*jobs must be >= 1 or -1"),
    ("cost.alpha", 0.0, r"cost\.alpha: Input should be greater than 0"),
    ("cost.Q", [[0.05, 0.0]], r"Q must be 2x2"),
    ("cost.Q", [[0.05, 0.01], [0.0, 0.05]], r"cost\.Q is not symmetric"),
    ("cost.P", [[1.0, 2.0], [2.0, 1.0]], r"cost\.P is not positive definite"),
    ("cost.R", -0.1, r"cost\.R is not positive definite"),
    ("constraints.x_min", [2.0, -2.0], r"x_min\[0\] = 2.0 is not below x_max\[0\]"),
    ("constraints.u_min", [0.1], r"0 is not inside \[u_min\[0\], u_max\[0\]\]"),
    ("constraints.u_min", [-0.5, -0.5], r"u_min and u_max differ in length"),
    (
        "disturbance.bound",
        [-0.01, 0.01],
        r"disturbance\.bound\.0: Input should be greater than or equal to 0",
    ),
    ("system.name", "vdp", r"system: .*unknown system 'vdp'"),
    ("system.params", {"g": 9.81}, r"unknown parameter\(s\) \['g'\]"),
]


@pytest.mark.parametrize(
    ("field", "value", "message"), BAD, ids=[b[0] + "=" + str(b[1]) for b in BAD]
)
def test_bad_field(tmp_path: Path, field: str, value: Any, message: str) -> None:
    data = _base()
    _set(data, field, value)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and "\n" not in text


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.yaml: file not found"):
        load_config(tmp_path / "nope.yaml")


def test_malformed_yaml_gives_line_and_column(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("name: x\nhorizon: [12\ncost: 1\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: malformed YAML: line \d+, column \d+"):
        load_config(p)


def test_top_level_must_be_a_mapping(tmp_path: Path) -> None:
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"expected a mapping"):
        load_config(p)


def test_yaml_tags_are_not_executed(tmp_path: Path) -> None:
    p = tmp_path / "evil.yaml"
    p.write_text("name: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(ConfigError, match="malformed YAML"):
        load_config(p)
