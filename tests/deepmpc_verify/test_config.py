"""Config loading: the shipped example, defaults, one-line errors."""

from __future__ import annotations

import copy
import os
import pickle
import stat
import time
import typing
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import BaseModel, ValidationError

from deepmpc_verify import config as config_module
from deepmpc_verify.config import (
    MAX_CONFIG_BYTES, Config, ConfigError, Design, _BoundedLoader, load_config, load_config_source, load_config_text,
    one_line, read_config_file, work_estimate,
)
from tests.conftest import EXAMPLES

#: A guard against hangs (huge arithmetic, reading a file whole), not a speed target: speed is measured in
#: benchmarks/, and a shared machine can be slow.
HANG_S = 30.0


def test_shipped_example_loads(wing_rock_path):
    cfg = load_config(wing_rock_path)
    dz = Design(cfg)
    assert dz.x_max == pytest.approx([np.pi / 6, np.pi / 3])
    assert dz.u_max == pytest.approx([np.pi / 4])
    assert cfg.uncertainty.model.saturation == pytest.approx(0.1523 / 5)
    assert dz.N == 20 and dz.N_gov == 80
    assert dz.W_bar == pytest.approx([0.25])


def _mutate(path, old, new):
    text = path.read_text()
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize("old,new,message", [
    ("horizon: 20", "horzon: 20", "mpc.horzon: unknown key (did you mean 'horizon'?)"),
    ("theta: 0.5", "theta: 1.5", "adaptive.theta: must satisfy 0 < theta < 1"),
    ("R: [[1]]", "R: [[-1]]", "mpc.R: must be symmetric positive definite (eigenvalue -1)"),
    ("Q: [[1, 0], [0, 1]]", "Q: [[1, 0], [0, -1]]", "mpc.Q: must be symmetric positive semi-definite (eigenvalue -1)"),
    ("B: [[0], [0.05]]", "B: [[0], [0.05], [1]]", "system.B: must be 2 x 1"),
    ("x0: [pi/30, pi/12]", "x0: [pi, pi/12]", "simulation.x0[0]: 3.14159 lies outside X"),
    ("x_min: [-pi/6, -pi/3]", "x_min: [0, -pi/3]", "constraints.x_min[0]: X must contain the origin (the regulation point) inside it, got x_min[0] = 0"),
    ("u_max: pi/4", "u_max: __import__('os')", "constraints.u_max"),
    ("activations: [relu, relu, tanh]", "activations: [relu, relu, tahn]", "did you mean 'tanh'"),
    ("layers: [2, 5, 5, 3]", "layers: [3, 5, 5, 3]", "network.layers: first layer must equal the number of states (2)"),
])
def test_bad_configs_get_one_line(wing_rock_path, old, new, message):
    with pytest.raises(ConfigError) as exc:
        load_config_text(_mutate(wing_rock_path, old, new))
    text = str(exc.value)
    assert message in text
    assert "\n" not in text


def test_yaml_alias_bomb_is_refused_fast():
    bomb = "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
    for k in range(1, 9):
        bomb += f"{chr(97 + k)}: &{chr(97 + k)} [" + ", ".join([f"*{chr(96 + k)}"] * 10) + "]\n"
    with pytest.raises(ConfigError, match="alias bomb"):
        load_config_text(bomb)


# --------------------------------------------------------------------------- issue 12: the classes of bad input


def _example(name="wing-rock") -> dict:
    return yaml.safe_load((EXAMPLES / f"{name}.yaml").read_text())


def _set(data: dict, path: str, value) -> dict:
    """``data`` with the value at ``a.b[1].c`` replaced (missing mappings created)."""
    data = copy.deepcopy(data)
    keys = [int(k) if k.isdigit() else k for k in path.replace("[", ".").replace("]", "").split(".")]
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {}) if isinstance(k, str) else node[k]
    node[keys[-1]] = value
    return data


def _refused(data_or_text, *fragments):
    load = load_config_text if isinstance(data_or_text, str) else load_config
    with pytest.raises(ConfigError) as exc:
        load(data_or_text)
    msg = str(exc.value)
    assert msg.isprintable(), msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_every_shipped_example_is_valid_and_within_every_budget():
    for path in sorted(EXAMPLES.glob("*.yaml")):
        cfg = load_config(path)
        w = work_estimate(cfg)
        assert w["mpc_size"] <= config_module.MAX_MPC_SIZE and w["simulated_steps"] <= config_module.MAX_SIMULATED_STEPS


# 1. + 2. integers: every integer field is an integer (not a boolean), with an upper bound that names the limit.

INT_FIELDS = {  # path -> (largest valid, what a value above it says)
    "seed": (2**64 - 1, "must satisfy 0 <= seed < 2**64"),
    "uncertainty.model.switch_period": (100_000, "must satisfy 1 <= switch_period <= 100000, got 100001"),
    "mpc.horizon": (250, "must satisfy 1 <= horizon <= 250, got 251"),
    "mpc.governor.horizon": (2000, "must satisfy 1 <= horizon <= 2000, got 2001"),
    "network.layers[1]": (64, "must satisfy 1 <= layers[1] <= 64, got 65"),
    "network.shallow_layers[1]": (64, "must satisfy 1 <= shallow_layers[1] <= 64, got 65"),
    "network.epochs": (200_000, "must satisfy 1 <= epochs <= 200000, got 200001"),
    "network.batch_size": (10_000, "must satisfy 1 <= batch_size <= 10000, got 10001"),
    "network.retrain_every": (100_000, "must satisfy 1 <= retrain_every <= 100000, got 100001"),
    "network.training_delay": (100_000, "must satisfy 0 <= training_delay <= 100000, got 100001"),
    "network.buffer.p_max": (10_000, "must satisfy 1 <= p_max <= 10000, got 10001"),
    "network.buffer.p0": (10_000, "must satisfy 1 <= p0 <= 10000, got 10001"),
    "simulation.steps": (100_000, "must satisfy 1 <= steps <= 100000, got 100001"),
    "simulation.episodes": (1000, "must satisfy 1 <= episodes <= 1000, got 1001"),
    "monte_carlo.runs": (100_000, "must satisfy 1 <= runs <= 100000, got 100001"),
}


def _int_fields(model=Config, prefix="") -> set[str]:
    """Every field of the schema whose type is (or holds) an int: the table above must cover them all."""
    out = set()
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        stack = [field.annotation]
        while stack:
            ann = stack.pop()
            if ann is int:
                out.add(path)
            elif isinstance(ann, type) and issubclass(ann, BaseModel):
                out |= _int_fields(ann, path + ".")
            else:
                stack.extend(typing.get_args(ann))
    return out


def test_the_table_covers_every_integer_field():
    assert _int_fields() == {p.split("[")[0] for p in INT_FIELDS}


@pytest.mark.parametrize("path", sorted(INT_FIELDS))
@pytest.mark.parametrize("value,fragment", [
    (True, "got true (a boolean)"),
    (False, "got false (a boolean)"),
    (3.0, "got the number 3.0"),
    ("3", "got the string '3' (a quoted number is a string)"),
])
def test_integer_fields_take_integers_only(path, value, fragment):
    top = INT_FIELDS[path][0]
    limits = f"from {'1' if path != 'network.training_delay' and path != 'seed' else '0'} to " + (
        "2**64 - 1" if path == "seed" else str(top))
    null = " or null" if path == "network.batch_size" else ""
    _refused(_set(_example(), path, value), f"{path}: expected an integer {limits}{null}, {fragment}")


@pytest.mark.parametrize("path", sorted(INT_FIELDS))
def test_integer_fields_have_an_upper_bound_named_in_the_error(path):
    top, fragment = INT_FIELDS[path]
    _refused(_set(_example(), path, top + 1), f"{path}: ", fragment)
    _refused(_set(_example(), path, 10**30), f"{path}: ")  # a 31-digit integer: refused, quickly
    _refused(_set(_example(), path, 10**1000), f"{path}: an integer of more than 40 digits")


@pytest.mark.parametrize("value", [-1, -(2**64), 2**64, 2**64 + 1, 10**25])
def test_seed_lies_in_0_to_2_64(value):
    _refused(_set(_example(), "seed", value), "seed: must satisfy 0 <= seed < 2**64")


def test_seed_extremes_are_valid():
    assert load_config(_set(_example(), "seed", 2**64 - 1)).seed == 2**64 - 1
    assert load_config(_set(_example(), "seed", 0)).seed == 0


# 1. numbers: finite, |v| <= 1e12, refused without huge-int arithmetic.

@pytest.mark.parametrize("path,value,fragment", [
    ("constraints.u_max", 1e157, "constraints.u_max: 1e+157 is out of range: numbers must be finite with |v| <= 1e+12"),
    ("constraints.u_max", "2e157", "constraints.u_max: 2e+157 is out of range"),
    ("constraints.u_max", 10**13, "constraints.u_max: 10000000000000 is out of range"),
    ("constraints.u_max", 10**35, "constraints.u_max: an integer of 36 digits is out of range"),
    ("constraints.x_max[0]", 10**1000, "constraints.x_max[0]: an integer of more than 40 digits"),
    ("constraints.x_max[0]", 10**40 + 1, "constraints.x_max[0]: an integer of more than 40 digits"),
    ("constraints.x_max[0]", 10**39, "constraints.x_max[0]: an integer of 40 digits is out of range"),
    ("constraints.x_max[0]", "1" * 1000, "constraints.x_max[0]: an integer of 1000 digits is out of range"),
    ("constraints.x_max[0]", "1e9999", "constraints.x_max[0]: a number literal is out of range"),
    ("constraints.x_max[0]", "10**10**10", "does not evaluate to a finite number"),
    ("constraints.x_max[0]", -1e13, "constraints.x_max[0]: -1e+13 is out of range"),
    ("system.A[0][1]", 1e150, "system.A[0][1]: 1e+150 is out of range"),
    ("mpc.Q", 1e13, "mpc.Q: 1e+13 is out of range"),
    ("adaptive.W_bar", [1e20], "adaptive.W_bar[0]: 1e+20 is out of range"),
    ("uncertainty.bound", 1e13, "uncertainty.bound: 1e+13 is out of range"),
    ("uncertainty.model.amplitude", "exp(100)", "uncertainty.model.amplitude: 2.68812e+43 is out of range"),
    ("system.dt", 1e-300, "system.dt: must lie in [1e-06, 1e+06] seconds"),
    ("system.dt", 1e7, "system.dt: must lie in [1e-06, 1e+06] seconds"),
    ("simulation.realtime_factor", 5e-324, "simulation.realtime_factor: must lie in [0.001, 1e+06], got 4.94066e-324"),
    ("simulation.realtime_factor", 1e-4, "simulation.realtime_factor: must lie in [0.001, 1e+06]"),
    ("simulation.realtime_factor", 1e7, "simulation.realtime_factor: must lie in [0.001, 1e+06]"),
    ("simulation.realtime_factor", True, "simulation.realtime_factor: expected a number, got true (a boolean)"),
    ("constraints.u_max", True, "constraints.u_max: expected a number or a list of numbers, got true (a boolean)"),
])
def test_numbers_out_of_range_are_refused_quickly(path, value, fragment):
    t0 = time.perf_counter()
    _refused(_set(_example(), path, value), fragment)
    assert time.perf_counter() - t0 < HANG_S


def test_a_huge_integer_in_the_yaml_is_refused_before_it_is_converted():
    text = (EXAMPLES / "wing-rock.yaml").read_text().replace("x_max: [pi/6, pi/3]", "x_max: [" + "9" * 900_000 + ", pi/3]")
    t0 = time.perf_counter()
    _refused(text, "constraints.x_max[0]: an integer of 900000 characters (line 15) is out of range")
    assert time.perf_counter() - t0 < HANG_S


@pytest.mark.parametrize("literal,how", [("010", "octal"), ("-0777", "octal"), ("1:30", "base 60"), ("1:30.5", "base 60")])
def test_yaml_1_1_octal_and_base_60_numbers_are_refused(literal, how):
    text = (EXAMPLES / "wing-rock.yaml").read_text().replace("steps: 400", f"steps: {literal}")
    _refused(text, f"simulation.steps: {literal} (line", f"as a number in {how}")


def test_the_pace_of_the_loop_is_bounded():
    _refused(_set(_set(_example(), "simulation.realtime_factor", 1e-3), "simulation.steps", 400),
             "simulation.realtime_factor: the paced Monte Carlo would sleep")
    bg = _set(_set(_example(), "network.trainer", "background"), "system.dt", 120)
    _refused(bg, "system.dt: the loop would be paced at dt / realtime_factor = 120 s per step, more than 60 s")
    ok = _set(_set(_example(), "simulation.realtime_factor", 1e6), "network.trainer", "background")
    assert work_estimate(load_config(ok))["pace_s"] == pytest.approx(0.05 / 1e6)


# 7. sizes: each budget, refused at validation with the limit named.

def _chain(d: int, m: int = 1, nonlinear: bool = False) -> dict:
    cfg = _example("pendulum")
    names = [f"x{i + 1}" for i in range(d)]
    inputs = [f"u{j + 1}" for j in range(m)]
    if nonlinear:
        g = [["0"] * m for _ in range(d)]
        for j in range(m):
            g[d - m + j][j] = "0.05"
        cfg["system"] = {"dt": 0.05, "states": names, "inputs": inputs, "g": g,
                         "f": [f"x{i + 1} + 0.05*x{i + 2}" for i in range(d - 1)] + [f"x{d} + 0.025*sin(x1)"]}
    else:
        A = 0.9 * np.eye(d) + 0.05 * np.eye(d, k=1)
        B = np.zeros((d, m))
        B[d - m:, :] = 0.05 * np.eye(m)
        cfg["system"] = {"dt": 0.05, "states": names, "inputs": inputs, "A": A.tolist(), "B": B.tolist()}
    cfg["constraints"] = {"x_min": [-1.0] * d, "x_max": [1.0] * d, "u_max": 20}
    cfg["uncertainty"] = {"bound": "auto", "model": {"kind": "expression", "h": ["0.1*sin(x1)"] * m, "noise_bound": 0.01}}
    cfg["mpc"] = {"horizon": 10, "Q": [1.0] * d, "R": [0.1] * m, "governor": {"horizon": 40}}
    cfg["adaptive"] = {"theta": 0.5, "W_bar": [0.2] * m}
    cfg["network"].update(layers=[d, 5, 3], activations=["relu", "tanh"], shallow_layers=[d, 3])
    cfg["simulation"] = {"x0": [0.0] * d, "steps": 20, "controllers": ["tube", "deep"]}
    return cfg


@pytest.mark.parametrize("d,m,nonlinear,fragment", [
    (10, 1, True, None),
    (11, 1, True, "system.states: a nonlinear prior may have at most 10 states, got 11"),
    (21, 1, True, "system.states: at most 20 states (10 with a nonlinear prior), got 21"),
    (40, 1, True, "system.states: at most 20 states"),
    (20, 1, False, None),
    (21, 1, False, "system.states: at most 20 states"),
    (8, 8, False, None),
    (9, 9, False, "system.inputs: at most 8 inputs, got 9"),
])
def test_states_and_inputs_are_bounded(d, m, nonlinear, fragment):
    t0 = time.perf_counter()
    if fragment is None:
        cfg = load_config(_chain(d, m, nonlinear))
        assert len(cfg.system.states) == d
    else:
        _refused(_chain(d, m, nonlinear), fragment)
    assert time.perf_counter() - t0 < HANG_S


@pytest.mark.parametrize("changes,fragment", [
    ({"mpc.horizon": 128}, "mpc.horizon: N m + d = 128*2 + 2 = 258 exceeds 256"),
    ({"mpc.governor.horizon": 1501}, "mpc.governor.horizon: N_g (d + m) = 1501*4 = 6004 exceeds 6000"),
    ({"network.layers": [2, 64, 64, 64, 62, 3]}, "network.layers: 257 hidden neurons in all exceed 256"),
    ({"network.shallow_layers": [2, 64, 64, 64, 64, 64]}, "network.shallow_layers: 320 hidden neurons in all exceed 256"),
    ({"network.layers": [2] + [3] * 9}, "network.layers: at most 8 hidden layers (after the input size), got 9"),
    ({"network.activations": ["relu"] * 9}, "network.activations: takes at most 8 entries, got 9"),
    ({"network.batch_size": 1, "network.buffer": {"p_max": 5000, "p0": 5000}},
     "network.epochs: one training takes epochs x ceil(p0 / batch_size) = 1000000 SGD steps, more than 200000"),
    ({"network.epochs": 200_000, "network.batch_size": None, "network.buffer": {"p_max": 100, "p0": 100}},
     "network.epochs: one training processes epochs x p0 = 20000000 samples, more than 10000000"),
    ({"network.epochs": 40_000, "monte_carlo.runs": 30}, "network: the Monte Carlo would train for 84000000 SGD steps"),
    ({"simulation.steps": 100_000, "monte_carlo.runs": 100}, "monte_carlo.runs: steps x runs x controllers = 100000 x 100 x 3"),
])
def test_work_budgets(changes, fragment):
    cfg = _example("pendulum")
    cfg["system"].update(inputs=["torque", "push"], g=[["1", "0"], ["0", "1"]])
    cfg["uncertainty"]["model"]["h"] = ["0.8 + 1.5*sin(theta)", "-0.6*tanh(5*omega)"]
    cfg["mpc"]["R"], cfg["adaptive"]["W_bar"] = [0.1, 0.1], [1.2, 1.2]
    cfg["simulation"]["controllers"] = ["tube", "shallow", "deep"]
    cfg["monte_carlo"]["runs"] = 20
    load_config(cfg)  # the base is valid
    for path, value in changes.items():
        cfg = _set(cfg, path, value)
    t0 = time.perf_counter()
    _refused(cfg, fragment)
    assert time.perf_counter() - t0 < HANG_S


def test_only_the_controllers_that_train_count_in_the_training_budget_and_episodes_multiply_it():
    """deep_frozen never trains; each episode repeats the retraining schedule and the closed-loop steps."""
    base = _set(_set(_example(), "network.epochs", 40_000), "monte_carlo.runs", 20)
    w = work_estimate(load_config(_set(base, "simulation.controllers", ["tube", "deep_frozen"])))
    assert w["sgd_steps"] == 0
    w1 = work_estimate(load_config(_set(base, "simulation.controllers", ["deep", "deep_frozen"])))
    assert w1["sgd_steps"] == 20 * 1 * 7 * 40_000 * 5  # runs x one trained controller x trainings x epochs ceil(50/10)
    w3 = work_estimate(load_config(_set(_set(base, "simulation.controllers", ["deep_frozen"]), "simulation.episodes", 3)))
    assert w3["trainings_per_run"] == 3 * 7 and w3["simulated_steps"] == 400 * 3 * 20
    _refused(_set(_set(base, "simulation.episodes", 1000), "simulation.controllers", ["tube", "deep_frozen"]),
             "monte_carlo.runs: steps x runs x controllers = 400 x 1000 episodes x 20 x 2 = 16000000")


def test_the_background_trainer_is_not_held_to_the_monte_carlo_training_budget():
    """It trains while the loop runs and skips an instant that finds it busy: bounded by the run's time."""
    cfg = _set(_set(_set(_example(), "network.epochs", 200_000), "network.trainer", "background"), "network.batch_size", None)
    assert work_estimate(load_config(cfg))["sgd_steps"] is None
    _refused(_set(cfg, "network.trainer", "deterministic"), "network: the Monte Carlo would train for")


# 3. YAML: tags, duplicate keys.

def _yaml(text):
    return yaml.load(text, Loader=_BoundedLoader)


@pytest.mark.parametrize("doc,tag", [
    ("a: !!set {x, y}", "!!set"), ("a: !!omap [x: 1]", "!!omap"), ("a: !!pairs [x: 1, x: 2]", "!!pairs"),
    ("a: !!binary aGk=", "!!binary"), ("a: !!timestamp 2024-01-01", "!!timestamp"), ("a: !foo bar", "!foo"),
    ("a: !!python/name:os.system", "!!python/name:os.system"), ("a: !!python/object/apply:os.system ['true']", "!!python/object/apply:os.system"),
    ("a: !<tag:example.com,2000:x> 1", "tag:example.com,2000:x"), ("a: [1, !!set {x}]", "!!set"),
    ("!!binary YQ==: 1", "!!binary"), ("a: !!value =", "!!value"), ("a: !!merge x", "!!merge"),
    ("a: !!python/tuple [1, 2]", "!!python/tuple"), ("a: {b: !!float 1, c: !foo%0Abar 2}", "!foo\\nbar"),
])
def test_yaml_tags_other_than_plain_are_refused_with_their_line(doc, tag):
    with pytest.raises(ConfigError) as exc:
        _yaml("x: 1\n" + doc)
    msg = str(exc.value)
    assert f"the tag '{tag}' is not allowed" in msg and "(line 2, column" in msg and "not valid YAML" in msg, msg
    assert msg.isprintable()


def test_plain_tags_and_dates_are_plain_values():
    assert _yaml("a: !!str 5\nb: !!int '5'\nc: !!float 1\nd: 2024-01-01\ne: =\nf: !!null ''\ng: !!bool yes") == {
        "a": "5", "b": 5, "c": 1.0, "d": "2024-01-01", "e": "=", "f": None, "g": True}


@pytest.mark.parametrize("doc,where", [
    ("a: 1\na: 2", "a: duplicate key 'a' (line 2, first at line 1)"),
    ("s:\n  b: 1\n  c: 2\n  b: 3", "s.b: duplicate key 'b' (line 4, first at line 2)"),
    ("s: {b: 1, b: 2}", "s.b: duplicate key 'b' (line 1, first at line 1)"),
    ("s: [{b: 1}, {c: 1, c: 2}]", "s[1].c: duplicate key 'c'"),
    ("a: 1\n'a': 2", "a: duplicate key 'a'"),
    ("1: x\n0x1: y", "[1]: duplicate key 1"),
    ("yes: x\ntrue: y", "[True]: duplicate key True"),
    ("\"a\\nb\": 1\n\"a\\nb\": 2", "['a\\nb']: duplicate key 'a\\nb'"),
    ("'a\\nb': 1\n\"a\\nb\": 2", None),  # single quotes: a backslash and an n; double: a newline
])
def test_duplicate_keys_are_refused_with_their_lines(doc, where):
    if where is None:
        assert len(_yaml(doc)) == 2
        return
    with pytest.raises(ConfigError) as exc:
        _yaml(doc)
    assert where in str(exc.value) and str(exc.value).isprintable(), str(exc.value)


def test_merge_keys_may_be_overridden():
    """<< is YAML's way to override: not a duplicate (only keys written twice in one mapping are)."""
    assert _yaml("base: &b {x: 1, y: 2}\nuse:\n  <<: *b\n  x: 3") == {"base": {"x": 1, "y": 2}, "use": {"x": 3, "y": 2}}


def test_a_set_of_states_would_depend_on_the_hash_seed_and_is_refused():
    text = (EXAMPLES / "wing-rock.yaml").read_text().replace("states: [roll_angle, roll_rate]",
                                                               "states: !!set {roll_angle, roll_rate}")
    _refused(text, "system.states: not valid YAML for a config (line 9, column 11): the tag '!!set' is not allowed")


def test_the_rules_hold_for_a_mapping_too():
    """A dict goes through the same loader (via YAML): a huge integer is refused by length, not converted."""
    _refused(_set(_example(), "seed", 10**5000), "seed: an integer of more than 40 digits is out of range")
    _refused(_set(_example(), "seed", 10**39), "seed: must satisfy 0 <= seed < 2**64")
    text = (EXAMPLES / "wing-rock.yaml").read_text().replace("seed: 0", "seed: " + "1" * 41)
    _refused(text, "seed: an integer of 41 characters (line 6)")


# 4. names and user text echoed into errors.

@pytest.mark.parametrize("name", ["roll_angle\n", "roll_angle\r", "roll\tangle", "roll_angle ", "\nroll_angle", "roll angle",
                                  "roll_angle\u2028", "roll_angle\x00", "1roll", "_roll", "roll-angle", "lambda", "None",
                                  "\uff52oll", ""])
def test_state_and_input_names_are_whole_identifiers(name):
    _refused(_set(_example(), "system.states", [name, "roll_rate"]), "system.states: ", "is not a valid name")
    _refused(_set(_example(), "system.inputs", [name]), "system.inputs: ", "is not a valid name")


@pytest.mark.parametrize("name", ["e", "pi", "sin", "atan2", "max"])
def test_names_of_the_expression_language_are_not_state_names(name):
    _refused(_set(_example(), "system.states", [name, "roll_rate"]),
             f"system.states: '{name}' is a name of the expression language")


@pytest.mark.parametrize("text", ["new\nline", "carriage\rreturn", "esc\x1b[31mred", "sep\u2028line", "tab\there",
                                  "fs\x1cline", "nel\x85line", "bidi\u202eevil"])
def test_user_text_in_any_error_stays_on_one_line(text):
    data = _example()
    unknown = copy.deepcopy(data)
    unknown["mpc"][text] = 1
    cases = [
        (unknown, "unknown key"),
        (_set(data, "network.activations", ["relu", "relu", text]), "unknown activation"),
        (_set(data, "name", text), "name: must be one line of printable text"),
        (_set(data, "constraints.u_max", f"sin({text})"), "constraints.u_max: "),
        (_set(data, "mpc.terminal", text), "mpc.terminal: "),
    ]
    for bad, fragment in cases:
        msg = _refused(bad, fragment)
        if fragment in ("unknown key", "unknown activation"):
            assert one_line(text) in msg, msg


def test_config_error_is_one_line_whoever_raises_it():
    assert str(ConfigError("a\nb\r\x1b[0m\u2028")) == "a\\nb\\r\\x1b[0m\\u2028"
    assert str(ConfigError(one_line("x\ny"))) == "x\\ny"  # idempotent
    assert str(pickle.loads(pickle.dumps(ConfigError("a\nb")))) == "a\\nb"


# 5. controllers, h on X.

@pytest.mark.parametrize("controllers,fragment", [
    ([], "simulation.controllers: must list at least one controller"),
    (["tube", "tube"], "simulation.controllers: controllers must be distinct"),
    (["tube", "deeper"], "simulation.controllers[1]: expected 'tube', 'shallow', 'deep' or 'deep_frozen', got the string "
                         "'deeper' (did you mean 'deep'?)"),
])
def test_controllers(controllers, fragment):
    _refused(_set(_example(), "simulation.controllers", controllers), fragment)


@pytest.mark.parametrize("h,fragment", [
    ("asin(2)", "asin(2): the argument may leave [-1, 1] on X"),
    ("theta**-1", "theta**(-1): a negative power has a pole at 0"),
    ("1/omega", "1 / omega: the denominator omega may be 0 on X"),
    ("log(theta)", "log(theta): the argument may be <= 0 on X"),
    ("sqrt(omega)", "sqrt(omega): the argument may be < 0 on X"),
    ("exp(500*omega)", "the value may be infinite on X"),
    ("1e12*exp(theta)*omega", "the value may exceed 1e+12 in magnitude on X"),
])
def test_h_not_real_finite_or_bounded_on_X_is_refused_at_validation(h, fragment):
    data = _set(_example("pendulum"), "uncertainty.model.h", [h])
    t0 = time.perf_counter()
    _refused(data, "uncertainty.model.h[0]: ", fragment)
    assert time.perf_counter() - t0 < HANG_S


# 6. the config file: read once, never past the limit, every failure one line.

def test_a_missing_file_a_folder_and_a_path_under_a_file(tmp_path):
    _refused(tmp_path / "nope.yaml", "nope.yaml: no such file")
    _refused(tmp_path, ": not a file")
    f = tmp_path / "f.yaml"
    f.write_text("x: 1")
    _refused(f / "sub.yaml", "sub.yaml: no such file")
    _refused(tmp_path / "a\x00b.yaml", "a\\x00b.yaml: cannot read (embedded null byte)")
    _refused(tmp_path / "two\nlines.yaml", "two\\nlines.yaml: no such file")


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "config.yaml"
    os.mkfifo(fifo)
    t0 = time.perf_counter()
    _refused(fifo, "config.yaml: not a file")
    assert time.perf_counter() - t0 < HANG_S


def _record_reads(monkeypatch) -> list:
    """The sizes asked of every read of the config file (through the loader's ``os.fdopen``)."""
    reads = []
    real_fdopen = os.fdopen

    def fdopen(*a, **k):
        fh = real_fdopen(*a, **k)
        real_read = fh.read
        fh.read = lambda n=-1: reads.append(n) or real_read(n)
        return fh

    monkeypatch.setattr(config_module.os, "fdopen", fdopen)
    return reads


def test_a_sparse_file_of_512_mb_is_refused_by_its_size_without_reading(tmp_path, monkeypatch):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as fh:
        fh.truncate(512 * 2**20)
    reads = _record_reads(monkeypatch)
    t0 = time.perf_counter()
    _refused(big, f"big.yaml: larger than {MAX_CONFIG_BYTES} bytes")
    assert time.perf_counter() - t0 < HANG_S and reads == []


def test_a_file_whose_size_is_not_known_is_read_at_most_limit_plus_one(tmp_path, monkeypatch):
    """A /proc-like file reports size 0: what is read is bounded all the same."""
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (3 * MAX_CONFIG_BYTES))
    real_fstat = os.fstat
    monkeypatch.setattr(config_module.os, "fstat", lambda fd: os.stat_result(
        (stat.S_IFREG | 0o644,) + tuple(real_fstat(fd))[1:6] + (0,) + tuple(real_fstat(fd))[7:10]))
    reads = _record_reads(monkeypatch)
    _refused(big, "larger than")
    assert reads == [MAX_CONFIG_BYTES + 1]


@pytest.mark.parametrize("error,fragment", [
    (PermissionError(13, "Permission denied"), "cannot read (Permission denied)"),
    (OSError(5, "Input/output error"), "cannot read (Input/output error)"),
    (IsADirectoryError(21, "Is a directory"), "cannot read (Is a directory)"),
    (OSError(36, "File name too long"), "cannot read (File name too long)"),
])
def test_a_file_that_cannot_be_opened_is_one_line(tmp_path, monkeypatch, error, fragment):
    """As in an unreadable folder (as root chmod does not deny reads, so the error is injected)."""
    target = tmp_path / "locked" / "config.yaml"
    real_open = os.open

    def fake_open(path, *a, **k):
        if os.fspath(path) == str(target):
            raise error
        return real_open(path, *a, **k)

    monkeypatch.setattr(config_module.os, "open", fake_open)
    _refused(target, f"{target}: {fragment}")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads through chmod 000")
def test_a_file_in_an_unreadable_folder_is_one_line(tmp_path):
    folder = tmp_path / "locked"
    folder.mkdir()
    (folder / "config.yaml").write_text((EXAMPLES / "wing-rock.yaml").read_text())
    folder.chmod(0)
    try:
        _refused(folder / "config.yaml", "cannot read (Permission denied)")
    finally:
        folder.chmod(0o755)


def test_a_read_error_is_one_line(tmp_path, monkeypatch):
    path = tmp_path / "config.yaml"
    path.write_text((EXAMPLES / "wing-rock.yaml").read_text())
    real_fdopen = os.fdopen

    def fdopen(*a, **k):
        fh = real_fdopen(*a, **k)

        def read(n=-1):
            raise OSError(5, "Input/output error")

        fh.read = read
        return fh

    monkeypatch.setattr(config_module.os, "fdopen", fdopen)
    _refused(path, "config.yaml: cannot read (Input/output error)")


def test_text_not_utf8_and_newlines(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes("name: caf\u00e9\n".encode("latin-1"))
    _refused(bad, "latin1.yaml: not UTF-8 text")
    text = (EXAMPLES / "wing-rock.yaml").read_text()
    crlf = tmp_path / "crlf.yaml"
    crlf.write_bytes(text.replace("\n", "\r\n").encode())
    cfg, read = load_config_source(crlf)
    assert read == text and cfg == load_config_text(text)
    assert read_config_file(EXAMPLES / "wing-rock.yaml") == text


def test_the_file_is_read_once(tmp_path, monkeypatch):
    path = tmp_path / "config.yaml"
    path.write_text((EXAMPLES / "wing-rock.yaml").read_text())
    opened = []
    real_open = os.open
    monkeypatch.setattr(config_module.os, "open", lambda p, *a, **k: opened.append(p) or real_open(p, *a, **k))
    _, text = load_config_source(path)
    assert opened == [str(path)] and text == path.read_text()


# uncertainty.scale: optional, (0, 1e6], finite; left out it leaves the config, its text and its hash as they were.

def test_uncertainty_scale_defaults_to_1_and_is_not_part_of_an_unscaled_config():
    from deepmpc_verify.config import config_sha256, config_text

    plain = load_config(_example())
    assert plain.uncertainty.scale == 1.0 and Design(plain).scale == 1.0
    assert "scale" not in config_text(plain)
    assert "scale" not in plain.model_dump()["uncertainty"]
    written = load_config(_set(_example(), "uncertainty.scale", 1))
    assert "scale" in config_text(written)
    assert config_sha256(written) != config_sha256(plain)  # the hash changes only when the key is written
    again = load_config_text(config_text(written))
    assert config_sha256(again) == config_sha256(written)


@pytest.mark.parametrize("value,fragment", [
    (0, "uncertainty.scale: must satisfy 0 < scale <= 1e+06, got 0"),
    (-0.5, "uncertainty.scale: must satisfy 0 < scale <= 1e+06, got -0.5"),
    (1e6 * (1 + 1e-15), "uncertainty.scale: must satisfy 0 < scale <= 1e+06"),
    (float("inf"), "uncertainty.scale: must be a finite number"),
    (float("nan"), "uncertainty.scale: must be a finite number"),
    (True, "uncertainty.scale: expected a number, got true (a boolean)"),
    ("pi/0", "uncertainty.scale"),
    ([1, 2], "uncertainty.scale"),
])
def test_uncertainty_scale_is_refused_out_of_its_range(value, fragment):
    msg = _refused(_set(_example(), "uncertainty.scale", value), fragment)
    assert "\n" not in msg


def test_uncertainty_scale_multiplies_W_bar_and_the_noise_of_the_design():
    dz = Design(load_config(_set(_example(), "uncertainty.scale", "1/4")))
    assert dz.scale == 0.25
    assert dz.W_bar == pytest.approx([0.25 * 0.25])
    assert dz.noise_bound == pytest.approx(0.25 * 0.1523)
    assert dz.noise_std == pytest.approx(0.25 * 0.1523 / 3)
    top = Design(load_config(_set(_example(), "uncertainty.scale", 1e6)))
    assert top.W_bar == pytest.approx([0.25e6])


def test_uncertainty_scale_is_in_the_json_schema():
    from deepmpc_verify.config import MAX_SCALE, json_schema

    prop = json_schema()["$defs"]["Uncertainty"]["properties"]["scale"]
    assert prop["default"] == 1.0 and prop["exclusiveMinimum"] == 0 and prop["maximum"] == MAX_SCALE
    assert "uncertainty.scale" in config_module.__doc__


# Issue 14: defaults that follow the plant, the schema describes every key, errors without a stray prefix.

@pytest.mark.parametrize("d", [2, 3, 5])
def test_the_shallow_network_default_follows_the_plant(d):
    """A plant with d states needs no network.shallow_layers: the default is [d, 3] (it was [2, 3] for every plant)."""
    from deepmpc_verify.config import config_sha256, config_text

    cfg = _chain(d)
    cfg["network"].pop("shallow_layers")
    loaded = load_config(cfg)
    assert loaded.network.shallow_layers == [d, 3]
    assert loaded.network.shallow_activations == ["tanh"]
    again = load_config_text(config_text(loaded))  # written out in the config that ran: the same config
    assert again.network.shallow_layers == [d, 3] and config_sha256(again) == config_sha256(loaded)
    # Written by the user, the same values give the same config and hash.
    written = copy.deepcopy(cfg)
    written["network"]["shallow_layers"] = [d, 3]
    assert config_sha256(load_config(written)) == config_sha256(loaded)


def test_a_shallow_default_of_an_unwritten_key_leaves_the_paper_hash_unchanged():
    from deepmpc_verify.config import config_sha256

    cfg = _example()
    assert cfg["network"]["shallow_layers"] == [2, 3]
    implicit = copy.deepcopy(cfg)
    implicit["network"].pop("shallow_layers")
    assert config_sha256(load_config(implicit)) == config_sha256(load_config(cfg))


def _schema_default_shown(default) -> str:
    """A default as the descriptions write it: lists without quotes, numbers as %g."""
    if isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, (int, float)):
        return f"{default:g}"
    if isinstance(default, list):
        return "[" + ", ".join(_schema_default_shown(v) for v in default) + "]"
    return str(default)


def test_every_key_of_the_schema_is_described_with_its_default():
    from deepmpc_verify.config import describe_key, schema_keys

    keys = schema_keys()
    assert len(keys) >= 70
    paths = {p for p, _, _ in keys}
    assert {"network.shallow_layers", "mpc.governor.horizon", "network.buffer.p0", "uncertainty.model.V0",
            "uncertainty.model.h", "mpc.tightening.x_margin", "monte_carlo.initial_state"} <= paths
    for path, variant, prop in keys:
        desc = prop.get("description", "")
        assert len(desc) > 20, path
        parts = describe_key(prop)
        assert parts["meaning"] and not parts["meaning"].startswith(("Default", "Unit")), path
        if "default" in prop:
            assert " Default: " in desc, f"{path}: the description does not state its default"
            default = prop["default"]
            if default is None or isinstance(default, dict):
                continue  # a default that is computed (from the plant, another key) or a whole section
            shown = _schema_default_shown(default)
            assert parts["default"].startswith(shown), f"{path}: default {shown!r}, described as {parts['default']!r}"
        else:
            assert desc.endswith(" Required."), f"{path}: no default, so it must say it is required"


def test_the_schema_points_only_to_what_is_shipped():
    """No repository file (docs/*.md, DESIGN), no paper label: the installed package has neither."""
    import json
    import re

    from deepmpc_verify.config import json_schema

    text = json.dumps(json_schema())
    for fragment in (".md", "docs/", "DESIGN", "README.md"):
        assert fragment not in text, fragment
    assert not re.search(r"\b(e|as|lem|prop|thm|s):[a-z_]", text), re.search(r"\b(e|as|lem|prop|thm|s):[a-z_]", text)
    assert 'README, section \\"The config\\"' in text and "deepmpc-verify example NAME" in text
    # every $defs entry is described too
    for name, sub in json_schema()["$defs"].items():
        assert sub.get("description"), name


def test_the_config_reference_describes_every_key_of_the_schema():
    """docs/CONFIG.md's table is the schema's: regenerate it with deepmpc_verify.config.schema_table() when this fails."""
    from deepmpc_verify.config import schema_keys, schema_table

    root = Path(__file__).resolve().parents[2]
    reference = (root / "docs" / "CONFIG.md").read_text()
    section = reference[reference.index("## The config"):reference.index("\n## ", reference.index("## The config") + 1)]
    assert schema_table() in section, "docs/CONFIG.md 'The config' table differs from schema_table()"
    assert "docs/CONFIG.md" in (root / "README.md").read_text(), "the README points to the config reference"
    for path, _, _ in schema_keys():
        assert f"| `{path}` |" in section, path


def test_no_error_of_the_corpus_has_a_stray_config_prefix():
    """A check of the whole config names its field (simulation.x0: ...), a YAML problem of the document its file."""
    corpus = sorted((Path(__file__).parent / "bad_configs").glob("*.yaml"))
    assert corpus
    for path in corpus:
        with pytest.raises(ConfigError) as exc:
            load_config(path)
        assert not str(exc.value).startswith("config:"), (path.name, str(exc.value))
    with pytest.raises(ConfigError, match=r"^simulation\.x0: needs 2 entries \(one per state\), got 1$"):
        load_config(_set(_example(), "simulation.x0", [0.1]))
    with pytest.raises(ConfigError, match=r"^f\.yaml: not valid YAML for a config \(line 1, column 1\): the tag '!!set'"):
        load_config_text("!!set {a, b}", "f.yaml")
    bomb = next(p for p in corpus if "billion" in p.name)
    with pytest.raises(ConfigError, match=rf"^{bomb}: YAML expands to more than"):
        load_config(bomb)


# Pydantic's errors in the tool's words: each error type the schema can produce, one line naming the field and what
# it expects; never pydantic's own phrases.

#: Phrases of pydantic's messages: none may reach the user.
PYDANTIC_PHRASES = ("Input should", "should have", "Field required", "Unable to extract", "Extra inputs",
                    "does not match any of the expected tags", "Value error", "validation error", "after validation",
                    "instance of", "entries, got 1 entries", "needs 1 entries", "1 expressions")


def _drop(data: dict, path: str) -> dict:
    data = copy.deepcopy(data)
    *parents, last = path.split(".")
    node = data
    for k in parents:
        node = node[k]
    del node[last]
    return data


def _pendulum_without_kind() -> dict:
    return _drop(_example("pendulum"), "uncertainty.model.kind")


@pytest.mark.parametrize("error_type,data,message", [
    ("union_tag_not_found", lambda: _drop(_example(), "uncertainty.model.kind"),
     "uncertainty.model: 'kind' is missing; expected one of 'wing_rock_paper', 'expression' (its keys are those of "
     "wing_rock_paper: add kind: wing_rock_paper)"),
    ("union_tag_not_found", _pendulum_without_kind,
     "uncertainty.model: 'kind' is missing; expected one of 'wing_rock_paper', 'expression' (its keys are those of "
     "expression: add kind: expression)"),
    ("union_tag_invalid", lambda: _set(_example(), "uncertainty.model.kind", "wingrock"),
     "uncertainty.model.kind: the string 'wingrock' is not a kind; expected one of 'wing_rock_paper', 'expression' "
     "(did you mean 'wing_rock_paper'?)"),
    ("union_tag_invalid", lambda: _set(_example(), "uncertainty.model.kind", 3),
     "uncertainty.model.kind: the integer 3 is not a kind; expected one of 'wing_rock_paper', 'expression'"),
    ("missing", lambda: _drop(_example(), "simulation.steps"),
     "simulation.steps: required key is missing (expected an integer from 1 to 100000)"),
    ("missing", lambda: _drop(_example(), "uncertainty.model.V0"),
     "uncertainty.model.V0: required key is missing (expected a list of numbers)"),
    ("missing", lambda: _drop(_example(), "system"), "system: required section is missing (it needs states, inputs)"),
    ("missing", lambda: _set(_example(), "mpc.tightening", {"x_margin": [0.1, 0.1]}),
     "mpc.tightening.u_margin: required key is missing (expected a list of numbers)"),
    ("extra_forbidden", lambda: _set(_example("pendulum"), "uncertainty.model.noise_bond", 0.1),
     "uncertainty.model.noise_bond: unknown key (did you mean 'noise_bound'?)"),
    ("string_type", lambda: _set(_example(), "name", 3), "name: expected a string, got the integer 3"),
    ("list_type", lambda: _set(_example(), "system.states", "roll_angle"),
     "system.states: expected a list of strings, got the string 'roll_angle'"),
    ("list_type", lambda: _set(_example(), "system.A", [[1, 0.05], 1]),
     "system.A[1]: expected a list of numbers, got the integer 1"),
    ("model_type", lambda: _set(_example(), "mpc", [20]),
     "mpc: expected a section (a mapping with keys horizon, Q, R, ...), got a list of numbers"),
    ("model_attributes_type", lambda: _set(_example(), "uncertainty.model", "wing_rock_paper"),
     "uncertainty.model: expected a section with kind 'wing_rock_paper' or 'expression', got the string "
     "'wing_rock_paper'"),
    ("int_type", lambda: _set(_example(), "mpc.governor.horizon", 80.5),
     "mpc.governor.horizon: expected an integer from 1 to 2000, got the number 80.5"),
    ("int_type", lambda: _set(_example(), "network.batch_size", "all"),
     "network.batch_size: expected an integer from 1 to 10000 or null, got the string 'all'"),
    ("float_type", lambda: _set(_example(), "system.dt", [0.05]), "system.dt: expected a number, got a list of numbers"),
    ("float_type", lambda: _set(_example(), "mpc.Q", {"roll_angle": 1}),
     "mpc.Q: expected a number, a list of numbers or a list of lists of numbers, got a mapping with key roll_angle"),
    ("float_type", lambda: _set(_example(), "adaptive.W_bar", [[0.25]]),
     "adaptive.W_bar: expected a number or a list of numbers, got a list of lists"),
    ("too_long", lambda: _set(_example(), "network.activations", ["relu"] * 8 + ["tanh"]),
     "network.activations: takes at most 8 entries, got 9"),
    ("string_too_long", lambda: _set(_example(), "name", "x" * 201), "name: takes at most 200 characters, got 201"),
    ("literal_error", lambda: _set(_example(), "mpc.terminal", "dar"),
     "mpc.terminal: expected 'dare' or 'lmi', got the string 'dar' (did you mean 'dare'?)"),
    ("literal_error", lambda: _set(_example(), "mpc.tightening", "rip"),
     "mpc.tightening: expected 'rpi', 'none' or a section (a mapping with keys x_margin, u_margin), got the string "
     "'rip' (did you mean 'rpi'?)"),
    ("literal_error", lambda: _set(_example(), "uncertainty.bound", "automatic"),
     "uncertainty.bound: expected 'auto', a number or a list of numbers, got the string 'automatic' "
     "(did you mean 'auto'?)"),
    ("literal_error", lambda: _set(_example(), "network.trainer", None),
     "network.trainer: expected 'deterministic' or 'background', got null"),
    ("greater_than", lambda: _set(_example(), "network.lr", 0), "network.lr: must satisfy lr > 0, got 0"),
    ("greater_than_equal", lambda: _set(_example(), "mpc.horizon", 0), "mpc.horizon: must satisfy 1 <= horizon <= 250, got 0"),
    ("greater_than_equal", lambda: _set(_example(), "uncertainty.model.noise_bound", -0.1),
     "uncertainty.model.noise_bound: must satisfy noise_bound >= 0, got -0.1"),
    ("less_than", lambda: _set(_example(), "network.momentum", 1), "network.momentum: must satisfy 0 <= momentum < 1, got 1"),
    ("less_than_equal", lambda: _set(_example(), "network.layers", [2, 65, 3]),
     "network.layers[1]: must satisfy 1 <= layers[1] <= 64, got 65"),
])
def test_each_pydantic_error_type_reads_in_the_tools_words(error_type, data, message):
    data = data()
    with pytest.raises(ValidationError) as raw:
        Config.model_validate(data)
    assert error_type in {e["type"] for e in raw.value.errors()}
    assert _refused(data) == message


@pytest.mark.parametrize("path,value,message", [
    ("simulation.x0", [0.1], "simulation.x0: needs 2 entries (one per state), got 1"),
    ("constraints.x_max", [1, 1, 1], "constraints.x_max: needs 2 entries (one per state), got 3"),
    ("adaptive.W_bar", [0.25, 0.25], "adaptive.W_bar: needs 1 entry (one per input), got 2"),
    ("constraints.u_max", [1, 1], "constraints.u_max: needs 1 entry (one per input), got 2"),
    ("mpc.Q", [1, 1, 1], "mpc.Q: as a diagonal needs 2 entries (one per state), got 3"),
    ("mpc.R", [1, 1], "mpc.R: as a diagonal needs 1 entry (one per input), got 2"),
    ("uncertainty.bound", [0.1, 0.1], "uncertainty.bound: needs 1 entry (one per input), got 2"),
    ("mpc.tightening", {"x_margin": [0.1], "u_margin": [0.1]},
     "mpc.tightening.x_margin: needs 2 entries (one per state), got 1"),
])
def test_lengths_name_the_count_in_words(path, value, message):
    assert _refused(_set(_example(), path, value)) == message


def test_counts_of_expressions_are_singular_for_one():
    assert _refused(_set(_example("pendulum"), "uncertainty.model.h", ["0", "0"])) == (
        "uncertainty.model.h: needs 1 expression (one per input), got 2")
    cfg = _example("pendulum")
    cfg["system"]["f"] = cfg["system"]["f"][:1]
    assert _refused(cfg).startswith("system.f: needs 2 expressions (one per state), got 1")


def _leaves(data, path=""):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, f"{path}.{k}" if path else k)
    elif isinstance(data, list) and data and not all(isinstance(x, (int, float, str)) for x in data):
        for i, v in enumerate(data):
            yield from _leaves(v, f"{path}[{i}]")
    yield path, data


@pytest.mark.parametrize("example", ["wing-rock", "pendulum"])
def test_no_pydantic_phrase_reaches_the_user_for_any_key_and_any_wrong_value(example):
    """Every key of two examples (sections, lists, entries) set to values of every wrong kind: one line that names
    the field, in the tool's words. Only the schema's checks run (model_validate), so this is quick."""
    from deepmpc_verify.config import _first_error

    base = _example(example)
    seen = set()
    for path, _ in _leaves(base):
        if not path:
            continue
        for bad in (True, None, "not a value", "", [], [[1]], {}, {"kind": 1}, -1, 0, 10**9, 0.5, [1.5, "x"]):
            data = _set(base, path, bad)
            try:
                Config.model_validate(data)
                continue
            except ValidationError as exc:
                seen |= {e["type"] for e in exc.errors()}
                msg = ConfigError(_first_error(exc, data)).args[0]
            assert msg.isprintable(), (path, bad, msg)
            assert not any(p in msg for p in PYDANTIC_PHRASES), (path, bad, msg)
            head = path.split(".")[0].split("[")[0]
            assert msg.startswith(head), (path, bad, msg)
    # the walk reached the classes of error the schema produces
    assert {"missing", "int_type", "float_type", "string_type", "list_type", "model_type", "literal_error",
            "greater_than_equal", "less_than_equal", "union_tag_invalid"} <= seen, seen


@pytest.mark.parametrize("error_type,ctx", [
    ("missing", None), ("extra_forbidden", None), ("string_type", None), ("int_type", None), ("float_type", None),
    ("bool_type", None), ("list_type", None), ("dict_type", None), ("model_type", {"class_name": "MPC"}),
    ("model_attributes_type", None), ("none_required", None), ("int_parsing", None), ("float_parsing", None),
    ("too_short", {"field_type": "List", "min_length": 1, "actual_length": 0}),
    ("too_long", {"field_type": "List", "max_length": 1, "actual_length": 2}),
    ("string_too_short", {"min_length": 1}), ("string_too_long", {"max_length": 1}),
    ("literal_error", {"expected": "'dare' or 'lmi'"}), ("greater_than", {"gt": 0}), ("greater_than_equal", {"ge": 1}),
    ("less_than", {"lt": 1}), ("less_than_equal", {"le": 250}), ("multiple_of", {"multiple_of": 2}),
    ("union_tag_not_found", {"discriminator": "'kind'"}),
    ("union_tag_invalid", {"discriminator": "'kind'", "tag": "x", "expected_tags": "'wing_rock_paper', 'expression'"}),
    ("string_pattern_mismatch", {"pattern": "x"}),
])
def test_every_error_type_has_a_translation(error_type, ctx):
    """Also the types this schema cannot produce today: a new field of another type still gets the tool's words."""
    from deepmpc_verify.config import _error_message

    loc = ("uncertainty", "model") if error_type.startswith("union_tag") else ("mpc", "horizon")
    e = {"type": error_type, "loc": loc, "msg": "Input should be whatever pydantic says", "input": "x", "ctx": ctx or {}}
    msg = _error_message(e, ".".join(loc))
    assert msg.startswith(".".join(loc)) and ": " in msg and msg.isprintable(), msg
    assert not any(p in msg for p in PYDANTIC_PHRASES), msg


def test_the_count_words():
    from deepmpc_verify.config import _count

    assert _count(1, "entry", "entries") == "1 entry" and _count(2, "entry", "entries") == "2 entries"
    assert _count(0, "expression") == "0 expressions" and _count(1, "row") == "1 row"
