"""The layered config: overlays, --set, and one clear line for each kind of bad config."""

from __future__ import annotations

from pathlib import Path

import pytest

from ttbot.config import config_dir, load_layers, merge_layers
from ttbot.config.loader import parse_set
from ttbot.config.report import effective_keys
from ttbot.errors import ConfigError
from ttbot.settings import load_config


def write(tmp_path: Path, text: str, name: str = "overlay.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_default_config_loads_with_the_itff_table_and_the_paper_frame(cfg):
    assert cfg.physics.table.length_m == 2.74
    assert cfg.physics.table.width_m == 1.525
    assert cfg.mode.name == "cooperative"
    assert cfg.frames.landing.to_world([0.0, 1.9, 0.4]) == pytest.approx([0.0, 0.75, 0.0], abs=1e-12)


def test_every_overlay_in_the_repo_loads():
    overlays = sorted((config_dir() / "modes").glob("*.toml")) + sorted((config_dir() / "scenarios").glob("*.toml"))
    assert len(overlays) >= 3
    for path in overlays:
        load_config([path])


def test_mode_overlays_toggle_cooperative_and_competitive():
    assert load_config([config_dir() / "modes" / "competitive.toml"]).mode.name == "competitive"
    assert load_config([config_dir() / "modes" / "cooperative.toml"]).mode.name == "cooperative"


def test_later_overlays_and_set_pairs_win(tmp_path):
    a = write(tmp_path, "[physics.ball]\nk_d = 0.10\n", "a.toml")
    b = write(tmp_path, "[physics.ball]\nk_d = 0.11\n", "b.toml")
    assert load_config([a, b]).physics.ball.k_d == 0.11
    assert load_config([b, a]).physics.ball.k_d == 0.10
    assert load_config([a, b], ["physics.ball.k_d=0.12"]).physics.ball.k_d == 0.12


def test_set_takes_toml_values_and_bare_strings():
    assert parse_set("a.b=3") == {"a": {"b": 3}}
    assert parse_set("a.b=[1, 2]") == {"a": {"b": [1, 2]}}
    assert parse_set("mode.name=competitive") == {"mode": {"name": "competitive"}}


def test_unknown_key_names_the_overlay_file_and_the_key(tmp_path):
    bad = write(tmp_path, "[physics.ball]\nk_dd = 0.1\n")
    with pytest.raises(ConfigError) as err:
        load_config([bad])
    assert str(err.value).startswith(f"{bad}: physics.ball.k_dd: expected one of the keys ")
    assert "found an unknown key" in str(err.value)
    assert "\n" not in str(err.value)


def test_wrong_type_names_file_key_expected_and_found(tmp_path):
    bad = write(tmp_path, '[physics.ball]\nk_d = "fast"\n')
    with pytest.raises(ConfigError) as err:
        load_config([bad])
    assert str(err.value) == f"{bad}: physics.ball.k_d: expected a number >= 0 and <= 1, found 'fast'"


def test_out_of_range_value_names_the_bound(tmp_path):
    bad = write(tmp_path, "[physics.table]\nrestitution = 1.4\n")
    with pytest.raises(ConfigError) as err:
        load_config([bad])
    assert str(err.value) == f"{bad}: physics.table.restitution: expected a number > 0 and <= 1, found 1.4"


def test_bad_set_value_is_reported_against_the_command_line():
    with pytest.raises(ConfigError) as err:
        load_config([], ["hitting.bounces_allowed=3"])
    assert str(err.value).startswith("--set: hitting.bounces_allowed: expected an integer >= 0 and <= 1")


def test_wrong_choice_and_wrong_list_length(tmp_path):
    with pytest.raises(ConfigError, match=r"mode.name: expected one of 'cooperative', 'competitive'"):
        load_config([], ["mode.name=friendly"])
    with pytest.raises(ConfigError, match=r"frames.landing.translation_m: expected 3 values"):
        load_config([], ["frames.landing.translation_m=[1.0, 2.0]"])


def test_a_bad_element_of_a_list_is_located_by_index():
    with pytest.raises(ConfigError, match=r"physics.racket.restitution_table\[1\]\[1\]: expected a number"):
        load_config([], ['physics.racket.restitution_table=[[4.0, 0.8], [7.0, "x"]]'])


def test_cross_field_rule_reports_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"physics.racket.restitution_table: expected increasing impact speeds"):
        load_config([], ["physics.racket.restitution_table=[[7.0, 0.8], [4.0, 0.85]]"])


def test_missing_file_and_invalid_toml_are_one_line_each(tmp_path):
    with pytest.raises(ConfigError, match="expected an existing TOML file, found 'no such file'"):
        load_config([tmp_path / "nope.toml"])
    broken = write(tmp_path, "[physics\nk_d = 1\n")
    with pytest.raises(ConfigError) as err:
        load_config([broken])
    assert str(err.value).startswith(f"{broken}: <root>: expected valid TOML")


def test_a_missing_key_is_reported_against_the_file_that_lacks_it(tmp_path, monkeypatch):
    default = (config_dir() / "default.toml").read_text()
    (tmp_path / "default.toml").write_text(default.replace('racket_frame = "racket"', ""))
    monkeypatch.setenv("TTBOT_CONFIG_DIR", str(tmp_path))
    with pytest.raises(ConfigError) as err:
        load_config()
    assert str(err.value) == (
        f"{tmp_path / 'default.toml'}: arm.racket_frame: expected a string, found nothing (missing key)"
    )


@pytest.mark.parametrize(
    ("pair", "old", "new"),
    [
        ("sim.time_scale=0.5", "sim.time_scale", "clock.scale"),
        ("sim.clock_epoch_s=1.0", "sim.clock_epoch_s", "clock.epoch_s"),
        ("world.k_d_scale=1.1", "world", "sim.world"),
        ("experiment.seed=4", "experiment", "sim.experiment"),
        ("perception.render.seed=2", "perception.render", "sim.render"),
    ],
)
def test_a_key_under_its_old_name_gets_one_line_naming_the_new_one(pair, old, new):
    with pytest.raises(ConfigError) as err:
        load_config([], [pair])
    assert str(err.value).startswith(f"--set: {old}: expected the key {new} (its new name)")


def test_an_old_name_in_an_overlay_file_names_the_file(tmp_path):
    overlay = write(tmp_path, "[world]\nk_d_scale = 1.1\n")
    with pytest.raises(ConfigError, match=rf"^{overlay}: world: expected the key sim.world \(its new name\)"):
        load_config([overlay])


def test_the_default_file_holds_only_the_robots_own_keys_and_the_code_the_rest(cfg):
    """Every key of config/default.toml is one without a default in the code (a robot's set-up),
    and every key without a default in the code is in the file: each key is declared once."""
    origin = merge_layers(load_layers())[1]
    keys = list(effective_keys(cfg, origin))
    in_file = {k.path for k in keys if k.source.endswith("default.toml")}
    required = {k.path for k in keys if k.source != "default"}
    assert in_file == required
    assert 60 <= len(in_file) <= 120 < len(keys)


def test_every_key_has_one_comment_from_the_dataclass_that_owns_it(cfg):
    origin = merge_layers(load_layers())[1]
    undocumented = [k.path for k in effective_keys(cfg, origin) if not k.comment]
    assert undocumented == []


def test_malformed_set_pair_is_rejected():
    with pytest.raises(ConfigError, match=r"expected dotted\.key=value"):
        parse_set("no-equals-sign")


def test_only_a_simulation_may_run_slowed():
    assert load_config([], ["clock.scale=0.5"]).clock.scale == 0.5
    with pytest.raises(ConfigError, match="live cameras ca"):
        load_config([], ["clock.scale=0.5", 'cameras.ca.source="0"'])
    with pytest.raises(ConfigError, match="real drives"):
        load_config([], ["clock.scale=0.5", "can.simulated=false"])
    with pytest.raises(ConfigError, match=r"clock\.scale"):
        load_config([], ["clock.scale=1.5"])


def test_the_capture_pairs_are_capture_cameras_enough_for_a_point_or_empty():
    assert load_config([], ["capture.incoming_cameras=[]"]).capture.incoming_cameras == ()
    with pytest.raises(ConfigError, match=r"capture\.incoming_cameras: expected names of capture\.cameras"):
        load_config([], ['capture.incoming_cameras=["ca", "ce"]'])
    with pytest.raises(ConfigError, match=r"capture\.return_cameras: expected empty or at least capture\.min_cameras"):
        load_config([], ['capture.return_cameras=["cc"]'])
