"""The report's controls and verdict rules on inputs whose answer is known: region exits and merges, matched
places, the within-variant baseline's permutation test, the retention rule, the attention references, the
batched traces, and the list of changed verdicts."""

import json

import numpy as np
import pytest
import torch

from collect import keys
from model import PRESETS, build_model
from report import analysis
from report.attention import gap_verdict, unit_image_difference
from report.context import FAILS, HOLDS, OPEN, Claim
from report.history import changed_verdicts
from report.retention import merge_passes, region_exit, retention, retention_verdict, state_features
from report.variants import PLACES, differences, matched_steps, unit_states
from train.internals import step_internals, step_internals_batch

REGION = (-2.0, -0.5, 1.0, 1.5)


def _pose(xy, yaw=0.0):
    xy = np.asarray(xy, float)
    return np.column_stack([xy, np.full(len(xy), yaw)])


def test_region_exit_is_the_first_step_after_the_first_pass():
    pose = _pose([[0, 0.5], [-1, 1.2], [-1.5, 1.2], [-2.2, 1.3], [-1, 1.2], [0, 0.5]])
    assert region_exit(pose, REGION) == 3
    assert region_exit(pose[[0, 5]], REGION) is None  # never entered
    assert region_exit(pose[[0, 1, 2]], REGION) is None  # never left


def test_merge_passes_label_the_branch_driven_since_the_fork():
    junctions, lines = ["fork_right", "merge_right"], ["main", "loop_right"]
    junction = np.array([-1, 0, 0, -1, -1, 1, 1, -1, -1, 0, -1, -1, 1, -1])
    line = np.array([0, 0, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0])  # the loop on the first pass only
    episode = {keys.LABEL_JUNCTION: junction, keys.LABEL_LINE: line}
    assert merge_passes(episode, junctions, lines) == [(7, 1), (13, 0)]


def test_matched_steps_need_the_place_and_the_heading():
    xs = np.arange(-0.5, 0.5, 0.005)
    pose = _pose(np.column_stack([xs, np.full(len(xs), 0.5)]))
    steps = matched_steps(pose, 0)
    assert steps is not None and len(steps) == len(PLACES)
    assert np.allclose(pose[steps, 0], [p[0] for p in PLACES], atol=0.003)
    assert matched_steps(_pose(pose[:, :2] + [0, 0.05]), 0) is None  # 5 cm off the places
    assert matched_steps(_pose(pose[:, :2], yaw=np.pi), 0) is None  # driving the other way
    assert matched_steps(pose, len(pose) - 10) is None  # the places lie before the start


def test_permutation_test_sees_a_label_effect_and_not_noise():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(3), 4)
    noise = [[rng.normal(size=(5, 3, 2, 4, 6))] for _ in labels]
    (layer,) = differences(noise, labels, seed=0)
    assert layer["p"] > 0.05 and abs(layer["excess"]) < 0.1
    shifted = [[s[0] + 1.5 * y] for s, y in zip(noise, labels)]
    (layer,) = differences(shifted, labels, seed=0)
    assert layer["p"] < 0.01 and layer["between"] > layer["within"] and layer["excess"] > 0.3


def test_retention_is_the_first_delay_at_chance_and_the_rule_can_fail():
    delays = [0, 10, 20, 30]
    assert retention([0.9, 0.9, 0.3, 0.9], 0.25, 48, delays) == 20
    assert retention([0.9, 0.9, 0.9, 0.9], 0.25, 48, delays) == 31
    assert retention([0.3, 0.9, 0.9, 0.9], 0.25, 48, delays) == 0
    assert retention([0.2, 0.9, 0.3], 0.25, 48, [-50, 0, 10]) == 10  # in-view delays (d < 0) do not count

    def rows(top, bottom, frame):
        return [{"retention": {"layer 3": t, "layer 1": b, "frame": f}} for t, b, f in zip(top, bottom, frame)]

    assert retention_verdict(rows([30, 31], [10, 20], [0, 0]), "layer 3", delays)[0] == HOLDS
    assert retention_verdict(rows([10, 10], [20, 20], [0, 0]), "layer 3", delays)[0] == FAILS
    assert retention_verdict(rows([0, 0], [0, 0], [0, 0]), "layer 3", delays)[0] == FAILS  # nothing kept anywhere
    assert retention_verdict(rows([30, 15], [20, 20], [0, 0]), "layer 3", delays)[0] == OPEN  # one seed of two
    blind = [dict(r, probe_reads=False) for r in rows([10, 10], [20, 20], [0, 0])]
    assert retention_verdict(blind, "layer 3", delays)[0] == OPEN  # a probe that cannot read in view: no power


def test_attention_gap_rule_needs_the_references_beaten():
    def row(gap, untrained, shuffled, switches=True):
        return {"specialisation": [{"max_gap": gap, "switches": switches}], "untrained": [{"max_gap": untrained}],
                "shuffled": [{"max_gap": shuffled}]}

    assert gap_verdict([row(0.3, 0.05, 0.02), row(0.25, 0.1, 0.01)])[0] == HOLDS
    assert gap_verdict([row(0.3, 0.2, 0.02)])[0] == OPEN  # beats it, but not twice over
    assert gap_verdict([row(0.1, 0.2, 0.02), row(0.1, 0.1, 0.3)])[0] == FAILS  # a random net does as well


def test_unit_image_difference_zero_for_identical_units():
    same = np.ones((4, 3, 2, 2, 3))
    assert unit_image_difference([same]) == [0.0]
    differ = same.copy()
    differ[:, 1] = 0.0
    # Pairs differ by 12, 12 and 0 pixels (mean 8); the units average 8 (12, 0, 12): a difference of 1.
    assert unit_image_difference([differ])[0] == pytest.approx(1.0)


def test_batched_internals_and_state_features_equal_batch_one():
    torch.manual_seed(0)
    model = build_model("mtafa", PRESETS["two_layer"])
    model.eval()
    frames = (torch.rand(3, 9, 1, 8, 12) > 0.7).float()
    actions = torch.rand(3, 9, 2) * 10
    batched = step_internals_batch(model, frames, actions)
    for b in range(3):
        single = step_internals(model, frames[b:b + 1], actions[b:b + 1])
        assert np.allclose(batched[b].predictions, single.predictions, atol=1e-6)
        assert np.allclose(batched[b].mixed[1], single.mixed[1], atol=1e-6)
    episodes = [{keys.IMAGE: frames[b, :, 0].numpy(), keys.ACTION: actions[b].numpy()} for b in range(3)]
    feats = state_features(model, episodes[:2] + [{k: v[:6] for k, v in episodes[2].items()}], [[2, 5], [8], [5]])
    alone = state_features(model, episodes[:1], [[2, 5]])
    assert set(feats[0]) == {"layer 1", "layer 2"} and feats[1]["layer 2"].shape[0] == 1
    assert np.allclose(feats[0]["layer 2"], alone[0]["layer 2"], atol=1e-6)
    units = unit_states(model, episodes[:2], [[3, 8], [5]])
    assert [u.shape for u in units[0]] == [(2, 3, 4, 8, 12), (2, 3, 8, 4, 6)]  # (K, N, C_l, h, w) per layer
    assert np.allclose(units[1][1], unit_states(model, episodes[1:2], [[5]])[0][1], atol=1e-6)
    traces = analysis.trace_batch(model, episodes[:2] + [{k: v[:6] for k, v in episodes[2].items()}])
    assert [len(t.predictions) for t in traces] == [9, 9, 6]


def test_changed_verdicts_name_the_rule_change_and_the_new(tmp_path):
    previous = tmp_path / "report.json"
    previous.write_text(json.dumps({"claims": [{"verdicts": [
        {"statement": "kept", "verdict": "holds"},
        {"statement": "the top layer changes least (Figure 7's reading)", "verdict": "holds"},
        {"statement": "gone", "verdict": "inconclusive"}]}]}))
    claim = Claim(2, "t", "p")
    claim.verdicts = [("kept", "does not hold", ""),
                      ("the top layer changes least (Figure 7's reading), and more so than with tau = 1", "holds", ""),
                      ("brand new", "holds", "")]
    lines = "\n".join(changed_verdicts(previous, [claim]))
    assert "kept: holds -> **does not hold** (same rule" in lines
    assert "tau = 1 control passed the old rule" in lines  # unchanged verdict, changed rule: listed with why
    assert "brand new: **holds** (new)" in lines and "(dropped) gone" in lines
    assert "nothing to compare" in changed_verdicts(tmp_path / "missing.json", [claim])[0]
