"""Plant presets, TOML round trip and validation of bad input (names the field, CLI exit 2)."""

import math
import subprocess
import sys

import pytest

from twinrotor.errors import TwinrotorInputError
from twinrotor.model import PARAM_NAMES, PRESETS, Plant, load_plant, save_plant


def test_default_is_table_3():
    """The default preset holds the paper's Table 3 values and the section 4.2 limits exactly."""
    P = Plant()
    table3 = dict(g=9.81, K_pp=0.2040, K_yy=0.0720, K_yp=0.0219, K_py=0.0068, D_p=0.8,
                  D_y=0.318, m_h=1.3872, l_cm=0.186, J_p=0.0384, J_y=0.0432)
    assert {k: getattr(P, k) for k in table3} == table3
    assert (P.u_p_max, P.u_y_max) == (24.0, 15.0)
    assert P.theta_max == pytest.approx(40.5 * math.pi / 180, rel=1e-15)
    assert PRESETS["quanser-reference-manual"].J_p == 0.0178
    assert PRESETS["quanser-reference-manual"].J_y == 0.0084


def test_toml_round_trip(tmp_path):
    """save_plant then load_plant returns an equal plant, for every preset."""
    for name, P in PRESETS.items():
        path = tmp_path / f"{name}.toml"
        save_plant(P, path)
        assert load_plant(path) == P


@pytest.mark.parametrize("text, needle", [
    ('preset = "quanser"\nm_h = -1.0\n', "m_h"),
    ('preset = "quanser"\nJ_p = 0.0\n', "J_p"),
    ('preset = "quanser"\nl_cm = -0.1\n', "l_cm"),
    ('preset = "quanser"\nD_y = -0.3\n', "D_y"),
    ('preset = "quanser"\nK_pp = nan\n', "K_pp"),
    ('preset = "quanser"\nJ_y = inf\n', "J_y"),
    ('preset = "quanser"\nmass = 1.0\n', "mass"),
    ('preset = "quanser"\nm_h = "heavy"\n', "m_h"),
    ('g = 9.81\n', "missing"),
    ('preset = "nope"\n', "nope"),
    ('m_h = = 1\n', "TOML"),
])
def test_bad_plant_file_names_the_field(tmp_path, text, needle):
    """Each bad plant file raises TwinrotorInputError whose message names the bad field or value."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(TwinrotorInputError, match=needle):
        load_plant(path)


def test_missing_key_listed(tmp_path):
    """A file without a preset and without some fields names each missing field."""
    path = tmp_path / "partial.toml"
    path.write_text("\n".join(f"{n} = 1.0" for n in PARAM_NAMES if n != "J_y"))
    with pytest.raises(TwinrotorInputError, match="J_y"):
        load_plant(path)


@pytest.mark.parametrize("prog", [["-m", "twinrotor", "derive-model"], ["-c", "import sys; from twinrotor.cli import derive_model_main as m; sys.exit(m())"]])
def test_cli_bad_plant_exits_2_without_traceback(tmp_path, prog):
    """The CLI prints the field and value on stderr and exits 2, with no traceback."""
    path = tmp_path / "bad.toml"
    path.write_text('preset = "quanser"\nm_h = -1.0\n')
    proc = subprocess.run([sys.executable, *prog, "--plant", str(path), "--out",
                           str(tmp_path / "gen")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "m_h" in proc.stderr and "-1" in proc.stderr
    assert "Traceback" not in proc.stderr
