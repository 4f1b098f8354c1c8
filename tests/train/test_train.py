import json
import math

import numpy as np
import pytest
import torch

from collect import open_dataset
from model import MODEL_NAMES, fused, native
from train.checkpoint import CheckpointError, load_checkpoint
from train.cli import main as train_main
from train.config import TrainConfig
from train.checkpoint import load_model
from train.evaluate import EvalConfig, evaluate_model
from train.evaluate import run as evaluate
from train.trainer import TrainingError, frames_to_tensor, run


def _cfg(data, out, **kw):
    base = dict(data=data, out=out, steps=8, seed=0, batch=4, window=6, eval_every=4, log_every=0,
                rerun="none", progress=False, threads=1)
    base.update(kw)
    return TrainConfig(**base)


def test_training_writes_a_self_describing_checkpoint(tiny_dataset, tmp_path):
    result = run(_cfg(tiny_dataset, tmp_path / "run"))
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert ckpt["step"] == 8 == result.step
    assert ckpt["model_name"] == "mtafa"
    assert ckpt["dataset"]["fingerprint"] == open_dataset(tiny_dataset).fingerprint()
    assert ckpt["dataset"]["image_shape"] == [8, 12]
    assert {"torch", "numpy", "zarr"} <= set(ckpt["versions"])
    assert ckpt["train_config"]["seed"] == 0 and "model_config" in ckpt and ckpt["optimizer_state"]
    assert set(ckpt["split"]["train"]).isdisjoint(ckpt["split"]["val"])
    assert math.isfinite(result.val_loss)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert [h["step"] for h in metrics["history"]] == [4, 8]


def test_training_is_deterministic_for_a_fixed_seed(tiny_dataset, tmp_path):
    a = run(_cfg(tiny_dataset, tmp_path / "a", steps=30, eval_every=30))
    b = run(_cfg(tiny_dataset, tmp_path / "b", steps=30, eval_every=30))
    assert a.train_loss == b.train_loss and a.val_loss == b.val_loss
    wa = load_checkpoint(tmp_path / "a")["model_state"]
    wb = load_checkpoint(tmp_path / "b")["model_state"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    c = run(_cfg(tiny_dataset, tmp_path / "c", steps=30, eval_every=30, seed=1))
    assert c.train_loss != a.train_loss


@pytest.mark.skipif(native.load_library()[0] is None, reason="no C compiler here: only the torch form runs")
def test_no_native_trains_the_torch_form_to_the_same_losses(tiny_dataset, tmp_path, monkeypatch):
    forms = []

    def counted(function: type, name: str) -> None:
        original = function.forward

        def forward(ctx, *args):
            forms.append(name)
            return original(ctx, *args)

        monkeypatch.setattr(function, "forward", staticmethod(forward))

    counted(native.NativeSequenceFunction, "C")
    counted(fused.SequenceFunction, "torch")
    c = run(_cfg(tiny_dataset, tmp_path / "c", steps=12, eval_every=12))
    t = run(_cfg(tiny_dataset, tmp_path / "t", steps=12, eval_every=12, native=False))
    assert forms == ["C"] * 12 + ["torch"] * 12  # the default run, then the --no-native one
    # The same function to float rounding: 12 steps of Adam keep the two runs within a hair of each other.
    assert t.train_loss == pytest.approx(c.train_loss, rel=1e-4) and t.val_loss == pytest.approx(c.val_loss, rel=1e-4)


class _Killed(Exception):
    pass


def killed_after_checkpoint(monkeypatch, at_step: int) -> None:
    """Make a run die right after writing its checkpoint of step `at_step`, as a kill would leave it."""
    import train.trainer as trainer

    save = trainer._Run.save

    def save_then_die(self, batches):
        save(self, batches)
        if self.step == at_step:
            raise _Killed

    monkeypatch.setattr(trainer._Run, "save", save_then_die)


def test_resume_reaches_the_same_loss_as_an_uninterrupted_run(tiny_dataset, tmp_path, monkeypatch):
    whole = run(_cfg(tiny_dataset, tmp_path / "whole", steps=12))
    with monkeypatch.context() as patch:
        killed_after_checkpoint(patch, 4)
        with pytest.raises(_Killed):
            run(_cfg(tiny_dataset, tmp_path / "parts", steps=12))
    resumed = run(_cfg(tiny_dataset, tmp_path / "parts", steps=12, resume=True))
    assert resumed.train_loss == whole.train_loss and resumed.val_loss == whole.val_loss
    a, b = load_checkpoint(tmp_path / "whole")["model_state"], load_checkpoint(tmp_path / "parts")["model_state"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_with_another_config_names_the_difference(tiny_dataset, tmp_path):
    run(_cfg(tiny_dataset, tmp_path / "r", steps=4))
    with pytest.raises(CheckpointError, match="lr"):
        run(_cfg(tiny_dataset, tmp_path / "r", steps=8, lr=0.1, resume=True))
    with pytest.raises(CheckpointError, match="already there"):
        run(_cfg(tiny_dataset, tmp_path / "r", steps=8))


def test_truncated_checkpoint_is_a_one_line_error(tiny_dataset, tmp_path):
    run(_cfg(tiny_dataset, tmp_path / "t", steps=4))
    path = tmp_path / "t" / "checkpoint.pt"
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="truncated or corrupt") as err:
        load_checkpoint(path)
    assert "\n" not in str(err.value)
    assert train_main(["--data", str(tiny_dataset), "--out", str(tmp_path / "t"), "--resume", "--rerun", "none",
                       "--no-progress"]) == 2


def test_exploding_loss_stops_and_names_the_last_good_checkpoint(tiny_dataset, tmp_path):
    with pytest.raises(TrainingError, match=r"step 1 .*checkpoint\.pt \(step 0\)"):
        run(_cfg(tiny_dataset, tmp_path / "x", max_loss=1e-9))
    assert load_checkpoint(tmp_path / "x")["step"] == 0  # the last good one is still there


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_trains_with_the_same_command(tiny_dataset, tmp_path, name):
    code = train_main(["--data", str(tiny_dataset), "--out", str(tmp_path / name), "--steps", "2",
                       "--model", name, "--batch", "2", "--window", "5", "--eval-every", "2", "--rerun", "none",
                       "--no-progress", "--threads", "1"])
    assert code == 0
    assert load_checkpoint(tmp_path / name)["model_name"] == name


def test_bad_flags_are_one_line_errors(tiny_dataset, tmp_path, capsys):
    assert train_main(["--data", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "o")]) == 2
    assert train_main(["--data", str(tiny_dataset), "--out", str(tmp_path / "o"), "--window", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("linetracer-train: ") for line in err)


def test_units_sets_the_generative_units_and_is_refused_where_there_are_none(tiny_dataset, tmp_path, capsys):
    code = train_main(["--data", str(tiny_dataset), "--out", str(tmp_path / "u5"), "--steps", "2", "--units", "5",
                       "--batch", "2", "--window", "5", "--eval-every", "2", "--rerun", "none", "--no-progress",
                       "--threads", "1"])
    assert code == 0
    model, ckpt = load_model(tmp_path / "u5")
    assert ckpt["model_config"]["num_units"] == 5 and model.attention.out_features == 3 * 5
    assert train_main(["--data", str(tiny_dataset), "--out", str(tmp_path / "o"), "--units", "2",
                       "--model", "lstm"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("linetracer-train: ")]
    assert err == ["linetracer-train: error: --units sets the generative units of mtafa and mtafa_noaction, not of lstm"]


def test_evaluation_scores_models_and_copy_last(tiny_dataset, tmp_path):
    run(_cfg(tiny_dataset, tmp_path / "m", steps=6))
    run(_cfg(tiny_dataset, tmp_path / "p", steps=6, model="prednet"))
    out = tmp_path / "eval.json"
    report = evaluate(EvalConfig(checkpoint=tmp_path / "m", data=tiny_dataset, out=out,
                                 baselines=(tmp_path / "p",), horizon=5, rollout_every=20, threads=1))
    assert set(report["models"]) == {"copy_last", "mtafa", "prednet"}
    assert json.loads(out.read_text())["dataset"]["fingerprint"] == open_dataset(tiny_dataset).fingerprint()
    table = out.with_suffix(".md").read_text()
    assert table.count("| mtafa | `") == 1  # one row in the metrics table
    assert table.count("| mtafa | ") == 3 and "| prednet | " in table  # and one each in the activity and split tables
    assert report["models"]["copy_last"]["activity"] is None
    assert len(report["models"]["mtafa"]["activity"]["temporal_std"]) == 3
    # copy-last's MSE is exactly the mean squared frame-to-frame change of the held-out episodes.
    ds = open_dataset(tiny_dataset)
    sq, n = 0.0, 0
    for e in report["episodes"]:
        frames = ds.episode(e)["observation.image"].astype(np.float64)
        sq += ((frames[1:] - frames[:-1]) ** 2).sum()
        n += frames[1:].size
    assert report["models"]["copy_last"]["mse_soft"] == pytest.approx(sq / n)
    # The pixel split: the two parts sum to the MSE; all of copy-last's error is on the pixels that changed.
    assert report["models"]["copy_last"]["pixel_split_soft"] == {"changed": pytest.approx(sq / n), "unchanged": 0.0}
    split = report["models"]["mtafa"]["pixel_split_soft"]
    assert split["changed"] > 0 and split["unchanged"] > 0
    assert split["changed"] + split["unchanged"] == pytest.approx(report["models"]["mtafa"]["mse_soft"])
    assert "| mtafa | " + f"{split['changed'] / (sq / n):.3f} | {split['unchanged'] / (sq / n):.3f} |" in table
    # Rolling copy-last out feeds its own prediction back, which is the last frame it saw: every horizon h
    # of a rollout starting at k predicts frame k + h by frame k - 1, soft or binarised alike.
    horizon, every = 5, 20
    roll, starts = np.zeros(horizon), 0
    for e in report["episodes"]:
        frames = ds.episode(e)["observation.image"].astype(np.float64)
        for k in range(every, len(frames) - horizon + 1, every):
            starts += 1
            roll += [((frames[k + h] - frames[k - 1]) ** 2).sum() for h in range(horizon)]
    expected = roll / (starts * frames[0].size)
    assert report["models"]["copy_last"]["frames"]["rollout_starts"] == starts > 0
    assert report["models"]["copy_last"]["rollout_mse_soft"] == pytest.approx(expected)
    assert report["models"]["copy_last"]["rollout_mse_binary"] == pytest.approx(expected)
    # A trained model's first rollout step is its next-frame prediction, stepped as in the whole-sequence pass.
    model, _ = load_model(tmp_path / "m")
    sq = 0.0
    for e in report["episodes"]:
        frames = ds.episode(e)["observation.image"]
        actions = torch.from_numpy(ds.episode(e)["action"].astype(np.float32))[None]  # (1, T, A)
        with torch.no_grad():
            predictions = model(frames_to_tensor(frames[None]), actions).predictions[0, :, 0].double().numpy()
        sq += sum(((predictions[k] - frames[k]) ** 2).sum() for k in range(every, len(frames) - horizon + 1, every))
    assert report["models"]["mtafa"]["rollout_mse_soft"][0] == pytest.approx(sq / (starts * frames[0].size), rel=1e-4)
    # Horizon 0: the same next-frame scores without a rollout, from a model that only has `forward`.

    class ForwardOnly(torch.nn.Module):
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, frames, actions):
            return self.inner(frames, actions)

    plain = evaluate_model(ForwardOnly(model), ds, report["episodes"], 0, 1)
    assert plain["mse_soft"] == pytest.approx(report["models"]["mtafa"]["mse_soft"])
    assert plain["junction_mse_soft"] == pytest.approx(report["models"]["mtafa"]["junction_mse_soft"], nan_ok=True)
    assert plain["frames"]["rollout_starts"] == 0 and plain["rollout_mse_soft"] == []
    for m in report["models"].values():
        assert len(m["rollout_mse_soft"]) == horizon and all(math.isfinite(v) for v in m["rollout_mse_soft"])
    assert report["goals"] and {g["baseline"] for g in report["goals"]} >= {"copy_last", "prednet"}


def test_evaluation_refuses_a_held_out_split_of_another_dataset(tiny_dataset, tmp_path):
    from collect import CollectConfig
    from collect import run as collect

    other = tmp_path / "other.zarr"
    collect(CollectConfig(out=str(other), variants="base", episodes=2, steps=30, seed=5, progress=False))
    run(_cfg(tiny_dataset, tmp_path / "m", steps=2))
    with pytest.raises(ValueError, match="another dataset"):
        evaluate(EvalConfig(checkpoint=tmp_path / "m", data=other, out=tmp_path / "e.json"))
    report = evaluate(EvalConfig(checkpoint=tmp_path / "m", data=other, out=tmp_path / "e.json", episodes="all",
                                 horizon=3, threads=1))
    assert report["episodes"] == [0, 1]


def test_a_warm_start_copies_the_shared_weights_and_leaves_the_rest_fresh(tmp_path):
    """--init-from: a learned-tau network warm-started from a table1 one has its weights and its own time
    constants (the source has none); a model that shares nothing is a one-line error."""
    from model import PRESETS, build_model
    from train.checkpoint import CheckpointError, save_checkpoint
    from train.trainer import _warm_start

    torch.manual_seed(1)
    source = build_model("mtafa", PRESETS["table1"])
    save_checkpoint(tmp_path / "checkpoint.pt", {"model_name": "mtafa", "model_state": source.state_dict()})
    torch.manual_seed(2)
    learned = build_model("mtafa", PRESETS["learned"])
    fresh_taus = learned.taus
    _warm_start(learned, tmp_path)
    for name, value in source.state_dict().items():
        assert torch.equal(learned.state_dict()[name], value), name
    assert learned.taus == fresh_taus
    with pytest.raises(CheckpointError, match="shares no parameter"):
        _warm_start(build_model("lstm", PRESETS["table1"]), tmp_path)


def test_a_saturated_pixel_head_is_named_at_each_validation(tiny_dataset, tmp_path, caplog):
    """The direct head clamps to [0, 1] with no gradient outside it: a run whose every logit left that range
    predicts one value for good (assets/model/RECIPE.md, the wide preset's seed 2), and says so."""
    run(_cfg(tiny_dataset, tmp_path / "a", steps=1))
    ckpt = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    ckpt["model_state"]["prediction_convs.0.bias"].fill_(-100.0)  # every logit far below the clamp
    torch.save(ckpt, tmp_path / "dead.pt")
    with caplog.at_level("WARNING", logger="train.trainer"):
        run(_cfg(tiny_dataset, tmp_path / "b", steps=4, eval_every=2, init_from=str(tmp_path / "dead.pt")))
    warnings = [r.getMessage() for r in caplog.records if "pixel head is saturated" in r.getMessage()]
    assert len(warnings) == 2 and warnings[0].startswith("step 2: every held-out prediction is 0:")
    history = json.loads((tmp_path / "b" / "metrics.json").read_text())["history"]
    assert [h["val_prediction_range"] for h in history] == [[0.0, 0.0], [0.0, 0.0]]
    caplog.clear()
    with caplog.at_level("WARNING", logger="train.trainer"):
        run(_cfg(tiny_dataset, tmp_path / "c", steps=4, eval_every=2))  # a healthy run says nothing
    assert not [r for r in caplog.records if "saturated" in r.getMessage()]
    low, high = json.loads((tmp_path / "c" / "metrics.json").read_text())["history"][-1]["val_prediction_range"]
    assert 0.0 <= low < high <= 1.0
