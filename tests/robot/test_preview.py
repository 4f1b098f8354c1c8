import json
import struct
import subprocess
import sys

from robot import make_track
from robot.preview import main


def test_writes_a_png_and_a_summary(tmp_path, capsys):
    out = tmp_path / "t.png"
    assert main(["--track", "procedural", "--seed", "3", "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    track = make_track("procedural", 3)
    x0, y0, x1, y1 = track.bounds_m()
    assert abs(width - (x1 - x0) / 0.01) <= 1 and abs(height - (y1 - y0) / 0.01) <= 1  # 1 cm a pixel
    text = capsys.readouterr().out
    assert "line main (main)" in text and "drawn: seed=3" in text


def test_family_flags_and_check(capsys):
    assert main(["--track", "procedural", "--seed", "1", "--check", "--family.crossing-probability", "1",
                 "--family.forks", "0", "0"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["--track", "procedural", "--seed", "1", "--family.crossing-probability", "1",
                 "--family.forks", "0", "0"]) == 0
    assert "(cross)" in capsys.readouterr().out


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["--track", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("linetracer-track: error: unknown track") and err.count("\n") == 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"lines": [{"points": [[0, 0], [1e9, 0]]}]}))
    assert main(["--track", str(bad), "--check"]) == 2
    assert "limit" in capsys.readouterr().err



def test_bad_family_value_is_one_line_and_exit_2(capsys):
    # FamilyConfig refuses it while tyro parses (tyro would draw its box): one line, the field named.
    assert main(["--track", "procedural", "--family.width-m", "0.5", "0.6"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("linetracer-track: error: FamilyConfig.width_m must be") and err.count("\n") == 1, err
    assert main(["--family.concave-probability", "2"]) == 2
    assert capsys.readouterr().err.startswith("linetracer-track: error: FamilyConfig.concave_probability must be")
    # A flag tyro itself refuses: tyro's message, as one line, and exit status 2.
    assert main(["--no-such-flag"]) == 2
    assert capsys.readouterr().err == "linetracer-track: error: unrecognized arguments: --no-such-flag (--help lists the flags)\n"


def test_the_command_prints_a_bad_family_value_as_one_line():
    done = subprocess.run([sys.executable, "-m", "robot.preview", "--track", "procedural", "--family.forks", "0", "9"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = [ln for ln in done.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("linetracer-track: error: FamilyConfig.forks must be"), done.stderr


def test_cue_delay_preview_shows_the_marks_and_check_checks_their_layout(tmp_path, capsys):
    out = tmp_path / "cue.png"
    # The track may come first, unflagged.
    assert main(["cue_delay", "--seed", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    track = make_track("cue_delay", 2)
    assert text.count("  mark ") == len(track.marks) and "probe of pair 0" in text
    data = out.read_bytes()
    width, height = struct.unpack(">II", data[16:24])
    x0, y0, x1, y1 = track.bounds_m()
    assert abs(width - (x1 - x0) / 0.005) <= 1 and abs(height - (y1 - y0) / 0.005) <= 1  # 5 mm a pixel
    assert main(["cue_delay", "--seed", "2", "--check"]) == 0
    assert capsys.readouterr().out == ""
    # Marks within the line sensors' reach fail the check: one line, exit status 2.
    assert main(["cue_delay", "--seed", "2", "--check", "--cue.mark-inner-m", "0.025"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("linetracer-track: error: track 'cue_delay': 16 layout problems: marks[0]") and err.count("\n") == 1
    assert "line sensors' reach" in err


def test_cue_delay_preview_paints_marks_in_their_roles_colours(tmp_path):
    from robot.preview import MARK_RGB, picture

    track = make_track("cue_delay", 2)
    rgb = picture(track)
    for role, color in MARK_RGB.items():
        assert (rgb == color).all(axis=2).sum() > 50 * sum(m.role == role for m in track.marks), role
