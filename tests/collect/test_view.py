from collect.view import main
from viz.sink import read_sidecar, verify_rrd


def test_linetracer_viz_writes_a_verified_recording(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "ep.rrd"
    assert main([str(tiny_dataset), "--episode", "1", "--rerun", f"file {out}"]) == 0
    ok, message = verify_rrd(out)
    assert ok, message
    assert read_sidecar(out)["rerun_sdk_version"].startswith("0.41")
    assert str(out) in capsys.readouterr().out


def test_linetracer_viz_bad_episode_is_one_line(tiny_dataset, capsys):
    assert main([str(tiny_dataset), "--episode", "99"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--episode" in err[0]
