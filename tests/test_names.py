"""Names are data: a name with a line break, a carriage return, a tab or a bidi override is
refused when its file is read (issue 18: a newline in a name ended the KRL comment it was
written into and made the rest a robot statement), with one line naming the field and the
character; free text (a description) may keep its line breaks; ordinary Unicode names pass."""

from pathlib import Path

import pytest
import yaml

from casp_twin.cli import main
from casp_twin.errors import InputError
from casp_twin.models.cell import load_cell
from casp_twin.models.motion import Motion
from casp_twin.models.text import first_refused

ROOT = Path(__file__).resolve().parents[1]
CELL = ROOT / "scenes" / "dual_cell.yaml"
MOTIONS = ROOT / "scenes" / "motions"


def _motion(name="tensile_25kN"):
    return yaml.safe_load((MOTIONS / f"{name}.yaml").read_text())


@pytest.mark.parametrize("char, code", [("\n", "U+000A"), ("\r\n", "U+000D"), ("\t", "U+0009"), ("\x1b", "U+001B"),
                                        ("\u202e", "U+202E"), ("\u2028", "U+2028"), ("\x85", "U+0085"), ("\u200b", "U+200B")])
def test_first_refused(char, code):
    hit = first_refused(f"pull{char}HALT")
    assert hit is not None and hit[0] == 4 and hit[1].startswith(code)


@pytest.mark.parametrize("name", ["Zugprobe Ø8 mm, S355 (ISO 6892-1)", "試験片-1", "µ-test_2 #3"])
def test_unicode_names_pass(name):
    assert first_refused(name) is None
    d = _motion()
    d["name"] = name
    assert Motion.from_dict(d, "m.yaml").name == name


@pytest.mark.parametrize("where", ["name", "load_paths.0.name", "fixture.name", "specimen.material",
                                   "two_robot.mode"])
def test_motion_name_with_a_line_break_refused(where, tmp_path, capsys):
    d = _motion("tensile_60kN_shared" if where.startswith("two_robot") else "tensile_25kN")
    node, *path = where.split(".")
    target = d
    keys = [node, *path]
    for k in keys[:-1]:
        target = target[int(k)] if k.isdigit() else target[k]
    last = keys[-1]
    target[last] = f"{target.get(last) or 'x'}\n$OUT[17]=TRUE"
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(d))
    rc = main(["place", "--cell", str(CELL), "--motion", str(p), "--top", "1", "--no-fallbacks"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "U+000A (LINE FEED)" in err and str(p) in err
    field = where.replace(".0.", "[0].")
    assert field in err, err
    assert "$OUT" not in err  # the name is not echoed


def test_description_may_have_line_breaks():
    d = _motion()
    d["description"] = "first line\n\tsecond line"
    assert Motion.from_dict(d, "m.yaml").description == "first line\n\tsecond line"
    d["description"] = "bidi \u202e override"
    with pytest.raises(InputError, match="U\\+202E"):
        Motion.from_dict(d, "m.yaml")


@pytest.mark.parametrize("field", ["metadata.name", "robots.0.tool.name"])
def test_cell_name_with_a_line_break_refused(field, tmp_path):
    d = yaml.safe_load(CELL.read_text())
    node = d
    keys = field.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    node[keys[-1]] = node[keys[-1]] + "\r\nHALT"
    p = tmp_path / "cell.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match="U\\+000D \\(CARRIAGE RETURN\\)") as e:
        load_cell(p)
    assert "\n" not in str(e.value) and "HALT" not in str(e.value)


@pytest.mark.parametrize("typo, hint", [("steeel", "did you mean 'steel'"), ("Aluminum", None), ("titanium", "")])
def test_material_name_must_be_known_for_a_simulated_specimen(typo, hint):
    """issue 18: a mistyped material name ran with no specimen force and reported
    'Simulation: OK'. A specimen with length and diameter (the simulation stretches it) must
    name a bundled material or give a material block; the parser says which names exist."""
    d = _motion()
    d["specimen"]["material"] = typo
    if hint is None:  # a bundled alias, any case
        assert Motion.from_dict(d, "m.yaml").specimen.law is not None
        return
    with pytest.raises(InputError, match="names no bundled material") as e:
        Motion.from_dict(d, "m.yaml")
    assert hint in str(e.value) and "aluminium" in str(e.value)
