"""One name and one default per setting: config schema, options, dataclass fields.

The config keys of a section are the fields of its settings dataclasses (but
those marked INTERNAL), the commands' options are ``--`` + key, and every
default the schema states is the dataclass's.
"""

import argparse
import copy
import dataclasses
from pathlib import Path

import pytest
import yaml

from oysterflow import carbonate, evaluate, orientation, reef, uncertainty
from oysterflow.centerline import Params
from oysterflow.clean import Cleaning
from oysterflow.cli import build_parser, options
from oysterflow.cli.demo import Demo
from oysterflow.errors import OysterflowError
from oysterflow.lift import Lifting
from oysterflow.tiling import DEFAULT_TILE_SIZE
from oysterflow.tiling.store import DEFAULT_CELL_SIZE

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())

# config section -> its settings dataclasses, and the keys that are no field
SECTIONS = {
    "centerline": ((Params,), {}),
    "cleaning": ((Cleaning,), {}),
    "lift": ((Lifting,), {}),
    "metrics": ((reef.Settings, uncertainty.Redrawing),
                {"bed_ring_width": orientation.RING_WIDTH}),
    "evaluation": ((evaluate.Settings,), {}),
    # the coefficients' null defaults stand for carbonate.EXAMPLE
    "carbonate": ((carbonate.Coefficients, carbonate.Tables), {}),
    "demo": ((Demo,), {"dir": "demo"}),
}
# options that are no config key: the workflow's demo is one cloud.laz of the
# generator's noise (Demo's docstring)
OPTIONS_ONLY = {"demo": {"n_files", "noise", "outliers"}}
# top-level keys and store keys with a default in the code
CONSTANTS = {("tile_size",): DEFAULT_TILE_SIZE, ("store", "cell_size"): DEFAULT_CELL_SIZE}
# section -> a command taking its keys as options (and the keys another command takes)
TILE_METRICS = {"bed_ring_width", "digitising_error", "uncertainty_draws"}
COMMANDS = {"centerline": "tile", "cleaning": "tile", "lift": "clip", "metrics": "merge",
            "evaluation": "evaluate", "carbonate": "carbonate", "demo": "demo"}


def section_defaults(cls_list, extra):
    """Key -> default of a section's settings (fields without one: absent)."""
    defaults = dict(extra)
    for cls in cls_list:
        for f in options.setting_fields(cls):
            if f.default is not dataclasses.MISSING:
                defaults[f.name] = f.default
    return defaults


def mismatches(schema) -> list[str]:
    """The schema's keys and defaults that disagree with the dataclasses."""
    wrong = []
    for section, (cls_list, extra) in SECTIONS.items():
        keys = schema["properties"][section]["properties"]
        fields = {f.name for cls in cls_list for f in options.setting_fields(cls)} | set(extra)
        fields -= OPTIONS_ONLY.get(section, set())
        wrong += [f"{section}.{k}: no field" for k in sorted(set(keys) - fields)]
        wrong += [f"{section}.{k}: no config key" for k in sorted(fields - set(keys))]
        defaults = section_defaults(cls_list, extra)
        for key, spec in keys.items():
            if "default" not in spec or (section == "carbonate" and spec["default"] is None):
                continue
            if key not in defaults or spec["default"] != defaults[key]:
                wrong.append(f"{section}.{key}: schema default {spec['default']!r}, "
                             f"code {defaults.get(key, 'none')!r}")
    for path, value in CONSTANTS.items():
        spec = schema
        for key in path:
            spec = spec["properties"][key]
        if spec["default"] != value:
            wrong.append(f"{'.'.join(path)}: schema default {spec['default']!r}, code {value!r}")
    return wrong


def test_schema_keys_and_defaults_are_the_dataclasses():
    assert mismatches(SCHEMA) == []


@pytest.mark.parametrize(("section", "key", "value"), [
    ("cleaning", "poisson_depth", 7), ("centerline", "max_points", 80),
    ("demo", "density", 20.0), ("metrics", "bed_ring_width", 0.1)])
def test_a_schema_default_that_differs_is_found(section, key, value):
    schema = copy.deepcopy(SCHEMA)
    schema["properties"][section]["properties"][key]["default"] = value
    assert mismatches(schema) == [f"{section}.{key}: schema default {value!r}, code "
                                  f"{section_defaults(*SECTIONS[section])[key]!r}"]


def test_a_renamed_key_is_found():
    schema = copy.deepcopy(SCHEMA)
    keys = schema["properties"]["cleaning"]["properties"]
    keys["outlier_k"] = keys.pop("outlier_neighbors")
    assert mismatches(schema) == ["cleaning.outlier_k: no field",
                                  "cleaning.outlier_neighbors: no config key",
                                  "cleaning.outlier_k: schema default 8, code 'none'"]


def defaults_of(command) -> dict:
    """Option dest -> default of a command's parser."""
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a.default for a in sub.choices[command]._actions}


@pytest.mark.parametrize("section", sorted(COMMANDS))
def test_every_key_is_an_option_of_its_command_with_the_schema_default(section):
    have = defaults_of(COMMANDS[section])
    for key, spec in SCHEMA["properties"][section]["properties"].items():
        if key == "dir" or (section == "metrics" and key in TILE_METRICS):
            continue
        assert key in have, f"oysterflow {COMMANDS[section]} has no --{key.replace('_', '-')}"
        if "default" in spec and section != "carbonate":  # carbonate: unset, for its YAML
            assert have[key] == spec["default"], key
    if section == "metrics":
        defaults = section_defaults(*SECTIONS["metrics"])
        redrawing = ("digitising_error", "uncertainty_draws")
        for command in ("tile", "lift"):  # the two ways of a tile job
            assert {k: defaults_of(command)[k] for k in redrawing} == {
                k: defaults[k] for k in redrawing}
        assert not TILE_METRICS & set(have)  # the merge redraws nothing
        assert defaults_of("tile")["bed_ring_width"] == spec_default("metrics", "bed_ring_width")


def spec_default(section, key):
    return SCHEMA["properties"][section]["properties"][key]["default"]


def test_top_level_keys_are_options_with_the_schema_default():
    for command in ("tile", "clip", "tile-points", "preflight"):
        have = defaults_of(command)
        assert have["points_crs"] == SCHEMA["properties"]["points_crs"]["default"]
        assert have["layer"] is None and have["id_field"] is None


def test_internal_fields_are_no_options_and_are_documented():
    have = defaults_of("tile")
    for cls in (Params, Lifting):
        assert cls.INTERNAL, cls
        for name in cls.INTERNAL:
            assert name not in have
            assert name in options.field_help(cls), f"{cls.__name__}.{name} undocumented"
    assert {f.name for f in dataclasses.fields(Params)} == (
        set(Params.INTERNAL) | set(SCHEMA["properties"]["centerline"]["properties"]))


def test_options_take_type_choices_default_and_help_from_the_field():
    parser = argparse.ArgumentParser()
    options.add_settings(parser, Cleaning, "cleaning")
    action = {a.dest: a for a in parser._actions}
    assert action["method"].choices == ("surface", "poisson", "outlier", "none")
    assert action["fit_degree"].choices == (1, 2) and action["fit_degree"].type is int
    assert action["poisson_trim"].type is float and action["poisson_trim"].default == 0.05
    assert action["poisson_max_shift"].help.startswith(
        "largest move of a point onto the Poisson surface, m (default: 0.005)")
    args = parser.parse_args(["--method", "poisson", "--poisson-depth", "7"])
    assert options.settings(args, Cleaning) == Cleaning("poisson", poisson_depth=7)
    with pytest.raises(SystemExit):
        parser.parse_args(["--method", "median"])


def test_unset_options_leave_the_defaults_and_bad_values_are_errors():
    parser = argparse.ArgumentParser()
    options.add_settings(parser, carbonate.Tables, "tables", unset=True)
    args = parser.parse_args(["--age-class", "2"])
    assert args.size_class is None
    assert options.settings(args, carbonate.Tables) == carbonate.Tables(age_class=2.0)
    parser = argparse.ArgumentParser()
    options.add_settings(parser, Params, "central line")
    with pytest.raises(OysterflowError, match="max_points >= 8"):
        options.settings(parser.parse_args(["--max-points", "5"]), Params)
