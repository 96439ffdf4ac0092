"""Settings: one declaration per dotted name, read by --set, config files and the CLI."""

import pytest

from core import settings
from core.model.constraints import TaskConstraints
from core.errors import InputError


def test_the_settings_design_md_promises_exist():
    names = settings.declarations()
    for name in ("tc.standoff_mm", "tc.fov_mm", "tc.theta1_deg", "tc.theta2_deg",
                 "loop.q_tol", "loop.w", "loop.max_iter"):
        assert name in names
        assert names[name].meaning


def test_assignments_are_typed_by_their_declaration():
    values = settings.parse_assignments(["tc.standoff_mm=550", "tc.fov_mm=300x240",
                                         "tc.resolution_px=640,512", "loop.max_iter=4"])
    assert values == {"tc.standoff_mm": 550.0, "tc.fov_mm": (300.0, 240.0),
                      "tc.resolution_px": (640, 512), "loop.max_iter": 4}
    tc = settings.build("tc", values)
    assert isinstance(tc, TaskConstraints) and tc.resolution_px == (640, 512)
    assert settings.build("loop", values).max_iter == 4


@pytest.mark.parametrize("item, message", [
    ("tc.standof_mm=500", "did you mean tc.standoff_mm"),
    ("tc.standoff_mm=far", "must be a number"),
    ("loop.max_iter=2.5", "whole number"),
    ("tc.fov_mm=300", "two numbers"),
    ("robot.tool_xyz_mm=0x150", "three numbers"),
    ("tc.standoff_mm", "key=value"),
    ("tc.standoff_mm=inf", "finite"),
])
def test_bad_assignments_say_what_to_type(item, message):
    with pytest.raises(InputError, match=message):
        settings.parse_assignments([item])


def test_config_file_uses_the_same_names(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text('[tc]\nstandoff_mm = 520\nfov_mm = [280, 224]\n\n[loop]\nq_tol = 0.05\n')
    values = settings.load_config(path)
    assert values == {"tc.standoff_mm": 520.0, "tc.fov_mm": (280.0, 224.0), "loop.q_tol": 0.05}
    path.write_text("[tc]\nstandoff = 520\n")
    with pytest.raises(InputError, match="unknown setting 'tc.standoff'"):
        settings.load_config(path)
    path.write_text("[tc\n")
    with pytest.raises(InputError, match="not valid TOML"):
        settings.load_config(path)


def test_defaults_round_trip_through_as_dict():
    for section in settings.SECTIONS:
        obj = settings.build(section)
        values = settings.as_dict(obj)
        assert settings.build(section, values) == obj
        assert all(settings.declarations()[k].default == v for k, v in values.items())


def test_config_table_lists_every_setting_with_unit():
    table = settings.config_table()
    for decl in settings.declarations().values():
        assert decl.name in table
    assert "320x256" in table and "deg" in table


def test_docs_settings_md_holds_every_setting_as_the_declarations_have_it():
    from pathlib import Path

    page = (Path(__file__).resolve().parent.parent / "docs" / "settings.md").read_text()
    tables = page.split("<!-- python -m core config --markdown -->\n")[1].split(
        "\n<!-- end -->")[0]
    assert tables == settings.config_markdown()  # regenerate with config --markdown
    rows = [line for line in tables.splitlines() if line.startswith("| `")]
    assert len(rows) == len(settings.declarations())
    assert "| `tc.standoff_mm` | 600 | mm |" in tables


def test_a_settings_record_holds_every_section_and_what_was_given():
    chosen = settings.Settings.of(settings.parse_assignments(["tc.standoff_mm=550",
                                                              "cell.setups=2"]))
    assert chosen.tc.standoff_mm == 550.0 and chosen.cell.setups == "2"
    assert chosen.given == {"tc.standoff_mm": 550.0, "cell.setups": "2"}
    assert chosen.loop == settings.build("loop") and chosen.robot == settings.build("robot")
    moved = chosen.but({"tc.standoff_mm": 600.0})
    assert moved.tc.standoff_mm == 600.0 and chosen.tc.standoff_mm == 550.0
    with pytest.raises(InputError, match="tc.standoff_mm"):
        settings.Settings.of({"tc.standoff_mm": -5.0})
