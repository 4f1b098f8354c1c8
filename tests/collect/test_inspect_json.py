"""linetracer-inspect --hashes and --against: where two datasets of different fingerprints part."""

import json
import shutil

import numpy as np
import zarr

from collect import keys, open_dataset
from collect.inspect import main


def test_hashes_and_against_find_the_first_episode_array_and_step_that_differ(shared_fake, tmp_path, capsys):
    copy = tmp_path / "copy.zarr"
    shutil.copytree(shared_fake, copy)
    assert main([str(shared_fake), "--against", str(copy)]) == 0
    assert "the same episodes" in capsys.readouterr().out
    ds = open_dataset(copy)
    episode, step = 4, 7
    row = int(ds.episode_starts[episode]) + step
    images = zarr.open_array(str(copy / "data" / keys.IMAGE), mode="r+")
    frame = np.asarray(images[row])
    images[row] = 1 - frame
    assert main([str(shared_fake), "--json", "--hashes", "--against", str(copy)]) == 0
    summary = json.loads(capsys.readouterr().out)
    other = open_dataset(copy)
    assert summary["array_hashes"][f"data/{keys.IMAGE}"] != other.array_hashes()[f"data/{keys.IMAGE}"]
    assert summary["array_hashes"][f"data/{keys.ACTION}"] == other.array_hashes()[f"data/{keys.ACTION}"]
    hashes = summary["episode_hashes"]
    assert len(hashes) == ds.num_episodes
    assert [i for i in range(len(hashes)) if hashes[i] != other.episode_hashes(i)] == [episode]
    d = summary["against"]
    assert not d["same_fingerprint"] and d["first_episode"] == episode
    assert d["arrays"] == {keys.IMAGE: {"first_step": step, "steps": 1, "max_abs": 1.0}}
    assert main([str(shared_fake), "--against", str(copy)]) == 0
    assert f"episode {episode} is the first to differ: {keys.IMAGE} from step {step}" in capsys.readouterr().out
