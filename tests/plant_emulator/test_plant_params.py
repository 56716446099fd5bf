"""Plant parameter loading, validation messages with field paths, dotted overrides, the CLI."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from plant_emulator.cli import main as cli_main
from plant_emulator.overrides import OverrideError, parse_override
from plant_emulator.params import PlantConfigError, PlantParams, default_plant_config_path, load_plant_params

REPO_TOML = Path(__file__).resolve().parents[2] / "config" / "plant.toml"


def test_default_config_loads_and_is_the_repo_file(monkeypatch):
    monkeypatch.delenv("HYDROTRACK_CONFIG_DIR", raising=False)
    assert default_plant_config_path() == REPO_TOML
    p = load_plant_params()
    assert isinstance(p, PlantParams)
    assert p.sensors.position_resolution_m == 25e-6
    assert p.valve.rated_current_A == pytest.approx(0.0357)


def _replace_value(text: str, key: str, new: str) -> str:
    """``text`` with the line ``key = <value>`` replaced by ``new``, whatever the value is today (a
    recalibration must not silently turn these tests into no-ops)."""
    out, n = re.subn(rf"^{key} = [^#\n]*", new + " ", text, count=1, flags=re.M)
    assert n == 1, f"no '{key} = ...' line in plant.toml"
    return out


def test_every_toml_value_has_a_source_comment():
    for n, line in enumerate(REPO_TOML.read_text().splitlines(), 1):
        s = line.strip()
        if "=" in s and not s.startswith("#"):
            assert "#" in s, f"plant.toml line {n} has no source comment: {s}"


def test_env_config_dir(tmp_path, monkeypatch):
    data = _replace_value(REPO_TOML.read_text(), "coulomb_N", "coulomb_N = 123.0")
    (tmp_path / "plant.toml").write_text(data)
    monkeypatch.setenv("HYDROTRACK_CONFIG_DIR", str(tmp_path))
    assert load_plant_params().friction.coulomb_N == 123.0


def test_override_applies():
    p = load_plant_params(None, ["friction.coulomb_N=180", "integration.substeps_per_sample=5", "seed=9"])
    assert p.friction.coulomb_N == 180.0
    assert p.integration.substeps_per_sample == 5
    assert p.seed == 9
    assert load_plant_params(None, ["leakage.null_bias_adjusted=false"]).leakage.null_bias_adjusted is False


@pytest.mark.parametrize(
    ("text", "value"),
    [("a.b=180", 180), ("a.b = 1.5e6", 1.5e6), ("a.b=true", True), ('a.b="x"', "x"), ("a=-3", -3)],
)
def test_parse_override_values(text, value):
    assert parse_override(text)[1] == value


@pytest.mark.parametrize("text", ["friction.coulomb_N", "=3", "friction..x=1", "friction.coulomb_N=",
                                  "a.b=abc",
                                  "a.b=[1, 2]"])
def test_parse_override_malformed(text):
    with pytest.raises(OverrideError):
        parse_override(text)


@pytest.mark.parametrize(
    ("text", "needle"),
    [("friction.colomb_N=1", "friction.colomb_N"), ("frction.coulomb_N=1", "frction"),
     ("friction=1", "is a section"), ("friction.coulomb_N.x=1", "not a section")],
)
def test_override_unknown_path_named(text, needle):
    with pytest.raises(PlantConfigError, match=None) as ei:
        load_plant_params(None, [text])
    assert needle in str(ei.value)


@pytest.mark.parametrize(
    ("override", "path"),
    [("load.moving_mass_kg=-3", "load.moving_mass_kg"), ("friction.coulomb_N=0", "friction.coulomb_N"),
     ("oil.bulk_modulus_Pa=-1e9", "oil.bulk_modulus_Pa"),
     ("valve.spool_damping_ratio=0", "valve.spool_damping_ratio"),
     ("integration.substeps_per_sample=0", "integration.substeps_per_sample"),
     ("friction.static_N=100", "friction"),  # below Coulomb
     ("cylinder.rod_diameter_m=0.05", "cylinder"),  # rod wider than the bore
     ("oil.supply_pressure_Pa=10e6", "oil"),  # above relief
     ("initial_position_m=0.5", "initial_position_m")],
)
def test_non_physical_values_rejected_with_path(override, path):
    with pytest.raises(PlantConfigError) as ei:
        load_plant_params(None, [override])
    msg = str(ei.value)
    assert path in msg, msg


def test_misspelled_key_in_file_is_an_error(tmp_path):
    bad = tmp_path / "plant.toml"
    bad.write_text(_replace_value(REPO_TOML.read_text(), "coulomb_N", "colomb_N = 150.0"))
    with pytest.raises(PlantConfigError) as ei:
        load_plant_params(bad)
    assert "friction.colomb_N" in str(ei.value) and "unknown key" in str(ei.value)
    assert "friction.coulomb_N" in str(ei.value)  # and the now missing one


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(PlantConfigError, match="not found"):
        load_plant_params(tmp_path / "nope.toml")
    (tmp_path / "b.toml").write_text("[valve\n")
    with pytest.raises(PlantConfigError, match="not valid TOML"):
        load_plant_params(tmp_path / "b.toml")


def test_cli_prints_params_json(capsys):
    argv = ["--print-params", "--plant-set", "friction.coulomb_N=180", "load.moving_mass_kg=25"]
    assert cli_main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["friction"]["coulomb_N"] == 180.0
    assert out["load"]["moving_mass_kg"] == 25.0
    with REPO_TOML.open("rb") as f:
        assert set(out) == set(tomllib.load(f))


def test_cli_rejects_bad_params(capsys):
    assert cli_main(["--plant-set", "friction.colomb_N=1"]) == 2
    assert "friction.colomb_N" in capsys.readouterr().err


def test_a_cross_port_bleed_the_valve_null_cannot_balance_is_an_error():
    """With the null adjusted at commissioning (the axis holds at zero current), the head port's null
    leakage must come from supply in a share between 0 and 1; a cross-port bleed beyond ~4.8 x the
    valve's null leakage would need a negative conductance (a plant that pumps oil from nowhere)."""
    lk = load_plant_params().leakage
    with pytest.raises(PlantConfigError, match="cross_port_m3_per_s_per_Pa"):
        load_plant_params(None, [f"leakage.cross_port_m3_per_s_per_Pa={10 * 2 * lk.valve_null_m3_per_s_per_Pa!r}"])
    # without the null adjustment any bleed is physical
    load_plant_params(None, [f"leakage.cross_port_m3_per_s_per_Pa={10 * 2 * lk.valve_null_m3_per_s_per_Pa!r}",
                             "leakage.null_bias_adjusted=false"])
