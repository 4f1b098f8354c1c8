"""`linetracer-collect --family.*`: a value FamilyConfig refuses is one line on stderr and exit status 2
(tyro, which builds the nested config while parsing, would draw its multi-line box); good values reach
the config."""

import subprocess
import sys

from collect.cli import main
from collect.config import CollectConfig
from commandline import parse

BAD = ["--out", "unused.zarr", "--variants", "procedural", "--family.width-m", "0.001", "0.02"]


def test_a_refused_family_value_is_one_line_naming_the_field(capsys):
    assert main(BAD) == 2
    err = capsys.readouterr().err
    assert err.startswith("linetracer-collect: error:") and err.count("\n") == 1, err
    assert "FamilyConfig.width_m must be" in err and "(0.001, 0.02)" in err


def test_the_command_exits_2_with_one_line(tmp_path):
    done = subprocess.run([sys.executable, "-m", "collect.cli", *BAD, "--family.concave-probability", "2"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = [ln for ln in done.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and "FamilyConfig." in lines[0], done.stderr
    assert not (tmp_path / "unused.zarr").exists()


def test_good_family_values_reach_the_config():
    cfg = parse(CollectConfig, ["--out", "x.zarr", "--variants", "procedural", "--family.width-m", "0.02", "0.02",
                                "--family.concave-probability", "1"], "linetracer-collect")
    assert cfg.family.width_m == (0.02, 0.02) and cfg.family.concave_probability == 1.0
    assert cfg.dataset_config()["family"]["concave_probability"] == 1.0
