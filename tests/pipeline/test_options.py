"""Job options -> PipelineConfig (worker.pipeline.options): unknown keys, wrong types and bad choices
are refused with one line naming the option; good options build the config the engine runs with."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from worker.pipeline.errors import PipelineError
from worker.pipeline.options import RANGES, OptionError, config_from_options, known_options, physics_options
from worker.pipeline.types import PhysicsParams, PipelineConfig

ROOT = Path(__file__).resolve().parents[2]


def test_good_options_build_the_config() -> None:
    cfg = config_from_options({"method": "fixed-depth", "fixed_depth_m": 4, "max_bridge_frames": 7,
                               "physics": {"cd": 0.5, "buoyancy": False}, "rolling_shutter_readout_s": None,
                               "_fault": "reserved for the service"})
    assert (cfg.method, cfg.fixed_depth_m, cfg.max_bridge_frames) == ("fixed-depth", 4, 7)
    assert cfg.physics.cd == 0.5 and cfg.physics.buoyancy is False and cfg.physics.mass_kg == 0.6
    assert cfg.rolling_shutter_readout_s is None
    assert config_from_options({}) == PipelineConfig() == config_from_options(None)
    assert config_from_options({"ball_model": "m.onnx"}).detector == "onnx"


def test_known_options_are_the_dataclass_fields() -> None:
    assert known_options() == sorted(f.name for f in dataclasses.fields(PipelineConfig))
    assert physics_options() == sorted(f.name for f in dataclasses.fields(PhysicsParams))


@pytest.mark.parametrize("options, option, needle", [
    ({"methd": "fixed-depth"}, "methd", "unknown option 'methd'; known: ball_class"),
    ({"method": "x"}, "method", "option 'method' must be 'reprojection' or 'fixed-depth', not 'x'"),
    ({"method": 1}, "method", "option 'method' must be 'reprojection' or 'fixed-depth', not 1"),
    ({"detector": "yolo"}, "detector", "option 'detector' must be 'classic' or 'onnx'"),
    ({"physics": {"cd": "abc"}}, "physics.cd", "option 'physics.cd' must be a number, not 'abc'"),
    ({"physics": {"cd": True}}, "physics.cd", "option 'physics.cd' must be a number, not True"),
    ({"physics": {"buoyancy": 1}}, "physics.buoyancy", "must be true or false, not 1"),
    ({"physics": {"drag": 1}}, "physics.drag", "unknown physics option 'drag'; known: buoyancy, cd"),
    ({"physics": [1, 2]}, "physics", "option 'physics' must be an object"),
    ({"max_bridge_frames": 5.5}, "max_bridge_frames", "option 'max_bridge_frames' must be an integer, not 5.5"),
    ({"ball_class": "32"}, "ball_class", "must be an integer, not '32'"),
    ({"fixed_depth_m": "3 m"}, "fixed_depth_m", "must be a number or null, not '3 m'"),
    ({"fixed_depth_m": float("inf")}, "fixed_depth_m", "must be a finite number or null, not inf"),
    ({"ball_model": ["a.onnx"]}, "ball_model", "option 'ball_model' must be a string or null"),
    ({"detector": "onnx"}, "ball_model", "needs 'ball_model'"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_bad_options_name_the_option(options: dict, option: str, needle: str) -> None:
    with pytest.raises(OptionError) as info:
        config_from_options(options)
    err = info.value
    assert isinstance(err, PipelineError) and err.code == "bad_option" and err.permanent
    assert needle in str(err) and "\n" not in str(err)
    assert err.option == option
    expected = physics_options() if option.startswith("physics") else [] if "needs" in needle else known_options()
    assert err.known == expected


def test_every_field_type_is_checked() -> None:
    """Each scalar field of PipelineConfig / PhysicsParams refuses a value of another JSON type, so a
    field added later is covered without a new rule here."""
    for cls, prefix in ((PipelineConfig, ""), (PhysicsParams, "physics.")):
        for name in typing.get_type_hints(cls):
            if name == "physics":
                continue
            wrong: object = {"not": "scalar"}
            options = {"physics": {name: wrong}} if prefix else {name: wrong}
            with pytest.raises(OptionError, match=f"option '{prefix}{name}' must be"):
                config_from_options(options)


@pytest.mark.parametrize("options, option, needle", [
    ({"physics": {"radius_m": 0}}, "physics.radius_m", "option 'physics.radius_m' must be greater than 0 and at most"),
    ({"max_bridge_frames": -3}, "max_bridge_frames", "option 'max_bridge_frames' must be at least 0 and at most 1000"),
    ({"conf_threshold": 7}, "conf_threshold", "option 'conf_threshold' must be greater than 0 and at most 1"),
    ({"fixed_depth_m": -1}, "fixed_depth_m", "option 'fixed_depth_m' must be greater than 0 and at most 100"),
    ({"rolling_shutter_readout_s": -0.5}, "rolling_shutter_readout_s", "must be at least 0 and less than 0.1"),
    ({"rolling_shutter_readout_s": 0.1}, "rolling_shutter_readout_s", "less than 0.1 (seconds), not 0.1"),
    ({"min_flight_frames": 2}, "min_flight_frames", "option 'min_flight_frames' must be at least 3"),
    ({"physics": {"mass_kg": -0.6}}, "physics.mass_kg", "must be greater than 0"),
    ({"physics": {"g_mps2": 0}}, "physics.g_mps2", "must be greater than 0"),
    ({"physics": {"cd": -0.1}}, "physics.cd", "must be at least 0"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_out_of_range_values_name_the_option_range_and_value(options: dict, option: str, needle: str) -> None:
    with pytest.raises(OptionError) as info:
        config_from_options(options)
    text = str(info.value)
    given = next(iter(options[option.split(".")[0]].values())) if option.startswith("physics.") else options[option]
    assert needle in text and text.endswith(f", not {given!r}") and "\n" not in text, text
    assert info.value.option == option


def test_range_edges_and_defaults_are_allowed() -> None:
    cfg = config_from_options({"max_bridge_frames": 0, "conf_threshold": 1, "rolling_shutter_readout_s": 0,
                               "min_flight_frames": 3, "physics": {"cd": 0, "rho_kgm3": 0, "lift_per_speed": -0.02}})
    assert (cfg.max_bridge_frames, cfg.conf_threshold, cfg.physics.cd, cfg.physics.lift_per_speed) == (0, 1, 0, -0.02)
    # Every default sits inside its own range (a range tighter than the engine's default is a bug).
    defaults = {**{f.name: getattr(PipelineConfig(), f.name) for f in dataclasses.fields(PipelineConfig)},
                **{f"physics.{f.name}": getattr(PhysicsParams(), f.name) for f in dataclasses.fields(PhysicsParams)}}
    for name, rng in RANGES.items():
        if defaults[name] is not None:
            assert rng.problem(defaults[name]) is None, name


def test_every_numeric_field_has_a_range() -> None:
    """A numeric field added to PipelineConfig / PhysicsParams without an entry in RANGES fails here."""
    numeric: set[str] = set()
    for cls, prefix in ((PipelineConfig, ""), (PhysicsParams, "physics.")):
        for name, hint in typing.get_type_hints(cls).items():
            args = set(typing.get_args(hint)) or {hint}
            if args & {int, float} and bool not in args:
                numeric.add(prefix + name)
    assert numeric, "no numeric fields found: the hint walk is broken"
    assert sorted(numeric - RANGES.keys()) == [], "numeric options without a range in options.RANGES"
    assert sorted(RANGES.keys() - numeric) == [], "RANGES names options that do not exist"


def test_null_keeps_the_default_at_both_levels() -> None:
    cfg = config_from_options({"fixed_depth_m": None, "physics": {"cd": None, "mass_kg": 0.62}})
    assert cfg.fixed_depth_m == PipelineConfig().fixed_depth_m
    assert cfg.physics.cd == PhysicsParams().cd and cfg.physics.mass_kg == 0.62
    assert config_from_options({"physics": {"cd": None}}) == PipelineConfig()


def test_buoyancy_that_outweighs_the_ball_is_refused() -> None:
    with pytest.raises(OptionError, match="no net gravity") as info:
        config_from_options({"physics": {"mass_kg": 0.01, "rho_kgm3": 4}})
    assert info.value.option == "physics"


def test_long_values_are_cut_in_the_message() -> None:
    with pytest.raises(OptionError) as info:
        config_from_options({"method": "x" * 500})
    assert len(str(info.value)) < 120


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "worker.cli", "analyze", *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


@pytest.mark.parametrize("given, needle", [
    ('{"methd": "fixed-depth"}', "unknown option 'methd'; known: "),
    ('{"physics": {"cd": "abc"}}', "option 'physics.cd' must be a number, not 'abc'"),
    ("{not json", "--options is not JSON"),
    ('["method"]', "--options must be a JSON object"),
], ids=["typo", "physics-type", "not-json", "not-object"])
def test_cli_bad_options_exit_2_with_one_line(tmp_path: Path, given: str, needle: str) -> None:
    proc = _cli(str(tmp_path / "clip.mp4"), "--calibration", str(tmp_path / "c.json"), "--options", given)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr, proc.stderr


def test_cli_options_json_and_flags_build_one_config() -> None:
    from worker.cli import build_parser
    from worker.commands.analyze import options_from_args

    parse = build_parser().parse_args
    opts = options_from_args(parse(["analyze", "v.mp4", "--calibration", "c.json", "--fixed-depth-m", "2.5",
                                    "--options", '{"method": "fixed-depth", "fixed_depth_m": 9, "physics": {"cd": 0.4}}']))
    cfg = config_from_options(opts)
    assert (cfg.method, cfg.fixed_depth_m, cfg.physics.cd) == ("fixed-depth", 2.5, 0.4)  # the flag wins
    opts = options_from_args(parse(["analyze", "v.mp4", "--calibration", "c.json", "--method", "reprojection",
                                    "--options", '{"method": "fixed-depth"}']))
    assert config_from_options(opts).method == "reprojection"
    assert config_from_options(options_from_args(parse(["analyze", "v.mp4", "--calibration", "c.json"]))) == \
        PipelineConfig()
