"""A newcomer's own config, written from the docs: what the tool tells them on the first
try (every mistake at once, each named truly; what validate checks; the command line)."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from satmpc_bench.config import packaged
from satmpc_bench.config.models import Experiment
from satmpc_bench.config.reading import load_config, parse_config
from satmpc_bench.config.yaml12 import load_yaml
from satmpc_bench.core.errors import ConfigError
from satmpc_bench.core.systems.expressions import ExpressionError, parse
from satmpc_bench.interface.cli import app
from satmpc_bench.interface.configs import validate
from tests.helpers import BAD, base_config, set_dotted

runner = CliRunner()

PENDULUM: dict[str, Any] = {
    "system": {
        "name": "pendulum",
        "states": ["theta", "omega"],
        "inputs": ["tau"],
        "params": {"g": 9.81, "l": 1.0, "m": 1.0, "b": 0.2},
        "ode": {
            "theta": "omega",
            "omega": "-g / l * sin(theta) - b * omega / (m * l**2) + tau / (m * l**2)",
        },
        "discretization": {"method": "rk4", "h": 0.1},
        "operating_point": {"x": [0, 0], "u": [0]},
    },
    "constraints": {"x_min": [-3, -6], "x_max": [3, 6], "u_min": [-2], "u_max": [2]},
    "cost": {"Q": 1.0, "R": 0.1},
    "horizon": 15,
}


def _errors(data: dict[str, Any], tmp_path: Path) -> list[str]:
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = list(info.value.lines)
    assert all(line.startswith(f"{path}: ") for line in lines), lines
    return [line.removeprefix(f"{path}: ") for line in lines]


def test_only_what_has_no_default_is_required() -> None:
    exp = parse_config(PENDULUM, Path("mine.yaml"))
    assert exp.name == "pendulum"  # from the system
    assert exp.disturbance.enabled is False and exp.disturbance.bound is None
    assert exp.cost.terminal.method == "auto"  # no P, no alpha: computed
    assert exp.cost.Q == [[1.0, 0.0], [0.0, 1.0]] and exp.cost.R == [[0.1]]
    assert exp.parallel.jobs == -1 and exp.sampling.n_samples == 5000
    assert exp.sampling.seed == 20190612


def test_shorthands_of_q_and_r_are_the_matrices_they_stand_for() -> None:
    diag = parse_config({**PENDULUM, "cost": {"Q": [2, 0.5], "R": 3}}, Path("m.yaml"))
    assert diag.cost.Q == [[2.0, 0.0], [0.0, 0.5]] and diag.cost.R == [[3.0]]
    full = parse_config({**PENDULUM, "cost": {"Q": [[2, 0], [0, 0.5]], "R": [[3]]}}, Path("m"))
    assert full.cost == diag.cost


def test_a_given_terminal_set_stays_given_and_a_bound_turns_the_disturbance_on() -> None:
    data = {**PENDULUM, "cost": {"Q": 1, "R": 1, "P": [[2, 0], [0, 2]], "alpha": 0.1}}
    data["disturbance"] = {"bound": [0.01, 0.01]}
    exp = parse_config(data, Path("m.yaml"))
    assert exp.cost.terminal.method == "given" and exp.disturbance.enabled is True


def test_every_mistake_is_reported_at_once_and_as_what_it_is(tmp_path: Path) -> None:
    data = yaml.safe_load(yaml.safe_dump(PENDULUM))
    data["horizn"] = data.pop("horizon")  # a typo of a required key
    data["constraints"]["x_maxx"] = data["constraints"].pop("x_max")
    data["cost"]["terminal"] = {"kapa": 1.2}
    data["system"]["ode"]["omega"] = "-g / l * sin(theta) + tau / (m * l^2)"
    data["disturbance"] = {"enabled": True}
    got = _errors(data, tmp_path)
    assert got == [
        "system.ode.omega: ^ is not a power here: use ** for powers (x**2) (column 35)",
        "constraints.x_maxx: unknown key; did you mean x_max?",
        "cost.terminal.kapa: unknown key; did you mean kappa?",
        "disturbance.bound: needed while the disturbance is enabled (or enabled: false)",
        "horizn: unknown key; did you mean horizon?",
    ]


def test_an_unknown_key_far_from_every_field_lists_the_known_ones(tmp_path: Path) -> None:
    got = _errors({**PENDULUM, "sampling": {"zzz": 1}}, tmp_path)
    assert got == ["sampling.zzz: unknown key (known keys: n_samples, seed, max_draws, box)"]


def test_cross_block_checks_are_all_reported(tmp_path: Path) -> None:
    data = yaml.safe_load(yaml.safe_dump(PENDULUM))
    data["constraints"].update(x_min=[-3], x_max=[3])  # one state's bounds of two
    data["cost"]["R"] = [[1, 2], [2, 1]]
    data["disturbance"] = {"bound": [0.1]}
    got = _errors(data, tmp_path)
    assert got == [
        "constraints.x_min has 1 entries, system has 2",
        "constraints.x_max has 1 entries, system has 2",
        "cost.R must be 1x1, got shape (2, 2)",
        "disturbance.bound has 1 entries, system has 2",
    ]


def test_a_quoted_number_is_a_string_and_refused(tmp_path: Path) -> None:
    got = _errors({**PENDULUM, "horizon": "15"}, tmp_path)
    assert got == [
        "horizon: Input should be a valid integer (got the string '15': write numbers "
        "without quotes)"
    ]


def test_yaml_reads_numbers_and_words_as_yaml_1_2_does() -> None:
    data = load_yaml("a: 1e-6\nb: 7.2e10\nc: off\nd: no\ne: true\nf: 12\ng: '0.5'\nh: -.inf")
    assert data == {"a": 1e-6, "b": 7.2e10, "c": "off", "d": "no", "e": True, "f": 12,
                    "g": "0.5", "h": float("-inf")}  # fmt: skip
    assert isinstance(data["f"], int)


def test_pi_and_e_are_constants_unless_declared() -> None:
    env = {"x": 2.0}
    from satmpc_bench.core.systems.expressions import FLOAT_OPS

    assert parse("pi * x + e", ["x"])(env, FLOAT_OPS) == pytest.approx(
        2 * 3.141592653589793 + 2.718281828459045
    )
    assert parse("e * x", ["x", "e"])({"x": 2.0, "e": 5.0}, FLOAT_OPS) == 10.0  # declared wins
    with pytest.raises(ExpressionError, match=r"unknown name 'tau' \(column 1\): declare it"):
        parse("tau * x", ["x"])
    with pytest.raises(ExpressionError, match=r"the operator % is not allowed"):
        parse("x % 2", ["x"])


UNSTABILISABLE = {
    "system": {
        "name": "unstab",
        "states": ["x1", "x2"],
        "inputs": ["u"],
        "ode": {"x1": "0.5 * x1", "x2": "u - x2"},
        "discretization": {"method": "euler", "h": 0.1},
        "operating_point": {"x": [0, 0], "u": [0]},
    },
    "constraints": {"x_min": [-1, -1], "x_max": [1, 1], "u_min": [-1], "u_max": [1]},
    "cost": {"Q": 1, "R": 1},
    "horizon": 10,
}


def test_validate_finds_what_run_would_find_before_its_first_sample(tmp_path: Path) -> None:
    path = tmp_path / "unstab.yaml"
    path.write_text(yaml.safe_dump(UNSTABILISABLE))
    with pytest.raises(ConfigError) as info:
        validate(path)
    assert info.value.lines == (
        f"{path}: cost.terminal: the linearisation at the operating point is not "
        "stabilisable: the mode(s) with eigenvalue 1.05 (|lambda| >= 1) cannot be moved by "
        "the inputs, so no local controller and no terminal set exist; check the equations "
        "and which inputs enter them",
    )
    ok = tmp_path / "pendulum.yaml"
    ok.write_text(yaml.safe_dump(PENDULUM))
    head, terminal, plan = validate(ok).splitlines()
    assert head == f"{ok}: ok (pendulum: 5000 samples, N = 15)"
    assert terminal.startswith("terminal set computed (kappa 1.1): alpha = ")
    assert plan.startswith("solvers planned here: reference: ipopt")


def test_no_raw_warning_from_any_packaged_or_bad_config(tmp_path: Path) -> None:
    """Warnings are errors here (pyproject's filterwarnings), and stated again: validating
    every packaged config and every bad config of the suite warns of nothing."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in packaged.names():
            assert ": ok (" in validate(packaged.resolve(Path(name)))
        for i, (field, value, _) in enumerate(BAD):
            data = base_config()
            set_dotted(data, field, value)
            path = tmp_path / f"bad{i}.yaml"
            path.write_text(yaml.safe_dump(data))
            with pytest.raises(ConfigError):
                validate(path)
        path = tmp_path / "unstab.yaml"
        path.write_text(yaml.safe_dump(UNSTABILISABLE))
        with pytest.raises(ConfigError):
            validate(path)


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["run", "x.yaml", "--samples", "abc"], "error: satmpc-bench run: Invalid value for "
         "'--samples': Input should be a valid integer, unable to parse string as an integer"),
        (["report", "--bogus"], "error: satmpc-bench report: No such option: --bogus"),
        (["nonesuch"], "error: satmpc-bench: No such command 'nonesuch'."),
    ],
)  # fmt: skip
def test_a_bad_command_line_is_one_error_line_and_exit_2(args: list[str], line: str) -> None:
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and r.output.strip() == line


def test_help_wraps_at_words_and_shows_flags_plainly() -> None:
    r = runner.invoke(app, ["check", "--help"], terminal_width=80)
    assert r.exit_code == 0
    lines = r.output.splitlines()
    assert all(len(line) <= 80 for line in lines)
    assert "(exact). Otherwise" not in r.output.replace("\n", " ").split("again")[0]
    assert "<bool>" not in r.output and "╭" not in r.output
    assert "  --force  " in runner.invoke(app, ["run", "--help"]).output


def test_the_command_line_answers_without_loading_the_library() -> None:
    """--help and --version import neither CasADi nor pandas; validate imports no pandas
    (the start-up figures themselves live in the docs, measured, not asserted here)."""
    code = (
        "import sys; from satmpc_bench.interface import cli; "
        "heavy = {'pandas', 'casadi', 'pyarrow', 'joblib', 'matplotlib'} & set(sys.modules); "
        "from satmpc_bench.interface import configs; "
        "later = {'pandas', 'pyarrow', 'joblib', 'matplotlib'} & set(sys.modules); "
        "print(sorted(heavy), sorted(later))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[] []"


def test_experiment_accepts_only_what_the_docs_promise() -> None:
    """The strict number types: a boolean or a string is never a number."""
    for bad in (True, "12", 12.5):
        with pytest.raises(ValueError):
            Experiment.model_validate({**PENDULUM, "horizon": bad})


def test_a_blocks_own_checks_are_all_reported(tmp_path: Path) -> None:
    data = yaml.safe_load(yaml.safe_dump(PENDULUM))
    data["constraints"].update(x_min=[3, -6], u_min=[2])  # two boxes upside down
    data["system"]["operating_point"]["u"] = [0, 0]
    assert _errors(data, tmp_path) == [
        "system: operating_point.u has 2 entries, system has 1",
        "constraints: x_min[0] = 3.0 is not below x_max[0] = 3.0",
        "constraints: u_min[0] = 2.0 is not below u_max[0] = 2.0",
    ]
