"""Config loading: the paper's values, overrides, and one clear error per bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from satmpc_bench.config.models import Experiment, SqpConfig
from satmpc_bench.config.reading import apply_overrides, load_config
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.execution.bench import baseline_of
from tests.helpers import BAD, CONFIGS, ROOT, base_config, set_dotted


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


@pytest.mark.parametrize(
    ("field", "value", "message"), BAD, ids=[b[0] + "=" + str(b[1]) for b in BAD]
)
def test_bad_field(tmp_path: Path, field: str, value: Any, message: str) -> None:
    data = base_config()
    set_dotted(data, field, value)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    lines = info.value.lines
    assert lines and all(line.startswith(f"{path}: ") and "\n" not in line for line in lines)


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


def test_the_baseline_preset_is_ipopt_everywhere_in_one_line() -> None:
    exp = load_config(CONFIGS / "paper-baseline.yaml")
    s = exp.solver
    assert s.preset == "baseline"
    assert (s.first, s.closed_loop, s.warm_start) == ("ipopt", "ipopt", False)
    assert (s.feasibility.method, s.feasibility.grid) == ("ipopt", 0)
    # the resolved config (as a manifest records it) reads back to the same experiment
    assert Experiment.model_validate(exp.model_dump(mode="json")) == exp
    # and it is the experiment the bench compares against: the paper's with IPOPT
    paper = load_config(CONFIGS / "paper.yaml")
    assert baseline_of(paper).solver.model_dump() == s.model_dump()


def test_every_config_field_says_what_it_means() -> None:
    """The generated config reference (docs/hooks.py) shows each field's description:
    a field without one would be a row that explains nothing (``auto`` / ``always`` /
    ``off`` of the solver switches among them)."""
    import typing

    from pydantic import BaseModel

    seen: list[type[BaseModel]] = []
    stack: list[Any] = [Experiment]
    while stack:
        tp = stack.pop()
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            if tp in seen:
                continue
            seen.append(tp)
            stack.extend(f.annotation for f in tp.model_fields.values())
        stack.extend(typing.get_args(tp))
    bare = [
        f"{model.__name__}.{name}"
        for model in seen
        for name, field in model.model_fields.items()
        if not (field.description or "").strip()
    ]
    assert len(seen) >= 15 and bare == []
    compiled = SqpConfig.model_fields["compiled"].description or ""
    assert all(f"`{value}`" in compiled for value in ("auto", "always", "off"))


def test_every_packaged_config_resolves_to_the_recorded_config() -> None:
    """The packaged variants of the paper's experiment say only what they change (``base:
    paper``); each resolves, field for field, to what it resolved to when it was a full
    copy (tests/data/packaged-configs.json, written by ``python -m tests.make_golden
    --configs`` before the rewrite). A deliberate change of a packaged config rewrites it."""
    import json

    from tests.make_golden import packaged_resolutions

    recorded = json.loads((ROOT / "tests" / "data" / "packaged-configs.json").read_text())
    assert packaged_resolutions() == recorded
    for name in ("smoke", "paper-baseline", "paper-as-yaml", "policies/paper"):
        # a few lines each, not a copy of the paper's 48
        text = (CONFIGS / f"{name}.yaml").read_text()
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        assert lines[0] == "base: paper" and len(lines) <= 12, name


def test_a_base_is_merged_key_by_key_and_null_removes(tmp_path: Path) -> None:
    (tmp_path / "mine.yaml").write_text(
        "base: paper\nname: mine\nsampling: {n_samples: 7}\ndisturbance: null\ncost: {R: 0.2}\n"
    )
    exp = load_config(tmp_path / "mine.yaml")
    paper = load_config(CONFIGS / "paper.yaml")
    assert exp.name == "mine" and exp.sampling.n_samples == 7
    assert exp.sampling.seed == paper.sampling.seed  # the rest of the block: the base's
    assert not exp.disturbance.enabled  # removed: the default (none)
    assert exp.cost.R == [[0.2]] and exp.cost.Q == paper.cost.Q and exp.cost.P == paper.cost.P
    (tmp_path / "child.yaml").write_text("base: mine.yaml\nhorizon: 10\n")  # a path, a chain
    child = load_config(tmp_path / "child.yaml")
    assert child.horizon == 10 and child.name == "mine" and child.sampling.n_samples == 7


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("base: nowhere\n", "base: no file"),
        ("base: nowhere.yaml\n", "base: no file"),  # a path: this folder's, not the cwd's
        ("base: 3\n", "base: must be a packaged config's name"),
        ("base: loop.yaml\n", "the bases form a cycle"),
    ],
)
def test_a_bad_base_is_one_line_naming_the_file(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "loop.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert len(err.value.lines) == 1 and err.value.lines[0].startswith(f"{path}: ")
    assert message in err.value.lines[0]
