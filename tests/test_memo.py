"""A computed terminal set is remembered per machine, keyed on what it depends on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from satmpc_bench.config.models import Experiment
from satmpc_bench.config.problem import resolve_terminal
from satmpc_bench.config.reading import load_config
from satmpc_bench.core.systems import terminal
from satmpc_bench.native import cache
from tests.helpers import CONFIGS


def _cstr() -> Experiment:
    return load_config(CONFIGS / "systems" / "cstr.yaml")


def test_a_remembered_terminal_set_is_the_computed_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    first, record = resolve_terminal(_cstr())
    assert record is not None and len(list((tmp_path / "memo").glob("terminal-*.json"))) == 1

    def no_compute(*args: object, **kwargs: object) -> None:
        raise AssertionError("computed a terminal set this machine remembers")

    with monkeypatch.context() as m:
        m.setattr(terminal, "terminal_ingredients", no_compute)
        again, record_again = resolve_terminal(_cstr())
    # Exactly the same experiment (P, alpha to the last bit) and record.
    assert again.model_dump() == first.model_dump()
    assert record_again == record


def test_another_model_or_weight_is_computed_anew(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    base = _cstr()
    _, a = resolve_terminal(base)
    data = base.model_dump(mode="json")
    data["cost"]["R"] = (2 * np.array(data["cost"]["R"], dtype=float)).tolist()
    _, b = resolve_terminal(Experiment.model_validate(data))
    assert a is not None and b is not None and a["P"] != b["P"]
    data = base.model_dump(mode="json")
    name = next(iter(base.system.model().params))
    data["system"]["params"] = {name: 1.05 * base.system.model().params[name]}
    _, c = resolve_terminal(Experiment.model_validate(data))
    assert c is not None and c["P"] != a["P"]
    assert len(list((tmp_path / "memo").glob("terminal-*.json"))) == 3
