"""Configuration: defaults, axis_defaults merging, and errors that name the field and the reason."""

import pytest

from daemon.cli import main
from daemon.config import ConfigError, default_config_path, load_config, parse_config


def test_default_config_file_is_valid_and_has_two_axes():
    cfg = load_config()
    assert list(cfg.axes) == ["x", "y"]
    assert cfg.hal.backend == "embedded"


def test_axis_defaults_merge_under_each_axis():
    cfg = parse_config({"axis_defaults": {"limits": {"velocity_m_per_s": 0.3}, "mechanics": {"mass_kg": 30}},
                        "axes": {"x": {"mechanics": {"mass_kg": 20}}, "y": {}}})
    assert cfg.axes["x"].mechanics.mass_kg == 20 and cfg.axes["y"].mechanics.mass_kg == 30
    assert cfg.axes["x"].limits.velocity_m_per_s == 0.3


@pytest.mark.parametrize("data, path, reason", [
    ({"axes": {"x": {"mechanics": {"mass_kg": -1}}}}, "axes.x.mechanics.mass_kg", "greater than 0"),
    ({"axes": {"x": {"limits": {"sof_min_m": 0.0}}}}, "axes.x.limits.sof_min_m", "Extra inputs"),
    ({"axes": {"x": {"limits": {"soft_min_m": 0.2, "soft_max_m": 0.1}}}}, "axes.x.limits.soft_min_m",
     "soft_min_m must be below"),
    ({"sample_period_s": "fast"}, "sample_period_s", "valid number"),
    ({"axes": {"x": {"controller": {"kind": "pid"}}}}, "axes.x.controller.kind", "'pd' or 'afc'"),
])
def test_errors_name_the_field_path_and_reason(data, path, reason):
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert any(p == path and reason in r for p, r in exc.value.errors), exc.value.errors


def test_check_config_cli_prints_every_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('sample_period_s = -1\n[axes.x.mechanics]\nmass_kg = 0\n[axes.x.valve]\nrated_current_mA = "a"\n')
    assert main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "sample_period_s: Input should be greater than or equal to 0.0001" in err
    assert "axes.x.mechanics.mass_kg" in err and "axes.x.valve.rated_current_mA" in err
    assert main(["check-config", str(default_config_path())]) == 0
    syntax = tmp_path / "syntax.toml"
    syntax.write_text("[axes\n")
    assert main(["check-config", str(syntax)]) == 2
    assert "(syntax)" in capsys.readouterr().err
