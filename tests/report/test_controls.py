"""The report's controls and verdict rules on inputs whose answer is known: region exits, matched places and
the in-region control, the within-variant baseline's permutation test, the variant probe's intervals,
recent-input control and retention rule, claim 4 counted per episode, the attention and image references,
the activity floor, the batched traces, and the list of changed verdicts."""

import json

import numpy as np
import pytest
import torch

from collect import keys
from model import PRESETS, build_model
from report import analysis
from report.attention import gap_verdict, image_verdict, unit_image_difference
from report.claims import episode_predictions, scenario_threshold, scenario_verdicts
from report.context import FAILS, HOLDS, OPEN, Claim
from report.history import changed_verdicts
from report.layers import ALIVE_STD_MIN, alive
from report.retention import (NONE, RECENT, RECENT_STEPS, beats, reads, recent_input, region_exit, retention,
                              retention_verdict, state_features)
from report.variants import CONTROL_X_M, PLACES, differences, matched_steps, region_steps, unit_states, variant_verdicts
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


def test_in_region_control_takes_the_first_pass_of_each_place_driving_west():
    xs = np.arange(0.0, -2.5, -0.005)  # driving west along the top straight, through the region
    pose = _pose(np.column_stack([xs, np.full(len(xs), 1.3)]), yaw=np.pi)
    steps = region_steps(pose, REGION)
    assert steps is not None and len(steps) == len(CONTROL_X_M)
    assert np.allclose(pose[steps, 0], CONTROL_X_M, atol=0.006) and all(pose[steps, 0] <= CONTROL_X_M)
    assert region_steps(_pose(pose[:, :2] + [0, 1.0]), REGION) is None  # never in the region
    short = pose[np.abs(pose[:, 0] + 1.0) < 0.4]  # in the region, but never as far as -1.625
    assert region_steps(short, REGION) is None


def _variant_row(after_p, control_p, excess=None):
    excess = excess or [0.1] * len(after_p)
    layers = [{"p": p, "excess": e} for p, e in zip(after_p, excess)]
    control = None if control_p is None else [{"p": p, "excess": 0.5} for p in control_p]
    return {"layers": layers, "control": control}


def test_claim_3_says_does_not_hold_only_when_the_in_region_control_passed():
    def verdicts(rows):
        return [(v, e) for _, v, e in variant_verdicts(rows, "table1")]

    differ = [_variant_row([0.01, 0.3], [0.001, 0.01], excess=[0.2, 0.1]) for _ in range(3)]
    assert [v for v, _ in verdicts(differ)] == [HOLDS, HOLDS]
    same = [_variant_row([0.6, 0.7], [0.001, 0.2]) for _ in range(3)]
    assert [v for v, _ in verdicts(same)] == [FAILS, FAILS]  # no difference after, where one was seen inside
    blind = [_variant_row([0.6, 0.7], [0.4, 0.5]) for _ in range(3)]  # the test sees nothing even inside
    (a, evidence_a), (b, _) = verdicts(blind)
    assert a == b == OPEN and evidence_a.startswith("not testable with these data")
    partly = same[:2] + [_variant_row([0.6, 0.7], None)]  # one seed with too few drives inside the region
    assert [v for v, _ in verdicts(partly)] == [OPEN, OPEN]
    assert [v for _, v, _ in variant_verdicts([], "table1")] == [OPEN, OPEN]


def test_claim_4_counts_episodes_not_steps():
    # 4 episodes of 3 steps: episode 1's steps split two to one, the mean probability decides.
    probabilities = np.array([[0.9, 0.1], [0.8, 0.2], [0.6, 0.4], [0.4, 0.6], [0.45, 0.55], [0.9, 0.1],
                              [0.2, 0.8], [0.3, 0.7], [0.1, 0.9], [0.5, 0.5], [0.7, 0.3], [0.6, 0.4]])
    episodes, predicted = episode_predictions(probabilities, np.repeat([7, 3, 9, 5], 3))
    assert episodes.tolist() == [3, 5, 7, 9] and predicted.tolist() == [0, 0, 0, 1]
    # 0.3 against chance 0.2 is "far above" over 3,800 steps (3 SE: 0.220) but not over 20 episodes (0.468).
    assert scenario_threshold(0.2, 3800) < 0.23 and scenario_threshold(0.2, 20) == pytest.approx(0.468, abs=1e-3)

    def row(top, bottom=0.3, frame=0.3):
        return {"top": top, "bottom": bottom, "frame": frame, "chance": 0.2, "episodes": 20}

    assert [v for _, v, _ in scenario_verdicts([row(0.3)] * 3)] == [FAILS, FAILS]
    assert [v for _, v, _ in scenario_verdicts([row(0.6)] * 3)] == [HOLDS, HOLDS]
    assert [v for _, v, _ in scenario_verdicts([row(0.6), row(0.3)])] == [OPEN, OPEN]


def _probe_row(top, bottom, recent, chance=0.25, in_view=True):
    """A seed's variant probe from per-delay correctness: (delays, drives) arrays of the top layer, layer 1 and
    the recent input."""
    delays = [-25, 0, 10, 20]
    correct = {"layer 2": np.asarray(top), "layer 1": np.asarray(bottom), RECENT: np.asarray(recent)}
    return {"retention": {s: retention(c, chance, delays, None if s == RECENT else correct[RECENT])
                          for s, c in correct.items()}, "reads_in_view": in_view}


def test_variant_probe_intervals_are_over_drives_and_retention_is_the_largest_delay_kept():
    right, wrong = np.ones(16, int), np.zeros(16, int)
    half = np.repeat([1, 0], 8)
    assert reads(right, 0.25) and reads(np.r_[np.ones(10), np.zeros(6)], 0.25) and not reads(half, 0.25) and not reads(np.r_[np.ones(6), np.zeros(10)], 0.25)
    assert beats(right, half) and not beats(half, half)
    assert not beats(np.r_[1, 1, 1, np.zeros(13)], wrong)  # 3 drives of 16 better: within the interval's noise
    assert beats(np.r_[np.ones(8), np.zeros(8)], wrong)
    delays = [-25, 0, 10, 20]
    assert retention(np.array([right, wrong, right, wrong]), 0.25, delays) == 10  # the largest, not the first drop
    assert retention(np.array([right, wrong, wrong, wrong]), 0.25, delays) == NONE  # d < 0 does not count
    assert retention(np.array([right, right, right, right]), 0.25, delays, control=np.array([right] * 4)) == NONE


def test_variant_probe_rule_holds_fails_and_is_inconclusive_when_the_recent_input_tells_as_much():
    right, wrong = np.ones(16, int), np.zeros(16, int)
    recent = [right, right, wrong, wrong]  # reads the track in view and at d = 0, forgets after
    holds = [_probe_row([right, right, right, wrong], [right, right, wrong, wrong], recent)] * 3
    assert retention_verdict(holds, "layer 2")[0] == HOLDS  # top: 10, layer 1: none
    fails = [_probe_row([right, right, wrong, wrong], [right, right, right, right], recent)] * 3
    assert retention_verdict(fails, "layer 2")[0] == FAILS  # layer 1 keeps it to 20, the top layer not at all
    as_well = [_probe_row([right, right, wrong, wrong], [right, right, wrong, wrong], recent)] * 3
    verdict, evidence = retention_verdict(as_well, "layer 2")
    assert verdict == OPEN and "neither layer beats the recent input" in evidence
    still_in_input = [_probe_row([right] * 4, [right] * 4, [right] * 4)] * 3  # the input tells it throughout
    assert retention_verdict(still_in_input, "layer 2")[0] == OPEN
    blind = [_probe_row([right, right, right, wrong], [right, right, wrong, wrong], recent, in_view=False)] * 3
    assert retention_verdict(blind, "layer 2")[0] == OPEN  # the recent input cannot be read in view: no power
    mixed = holds[:2] + fails[:1]
    assert retention_verdict(mixed, "layer 2")[0] == OPEN


def test_recent_input_is_the_last_frames_and_commands():
    frames = np.arange(40 * 2 * 3).reshape(40, 2, 3) % 2
    actions = np.arange(80, dtype=float).reshape(40, 2)
    episode = {keys.IMAGE: frames, keys.ACTION: actions}
    x = recent_input(episode, [30, 24])
    assert x.shape == (2, RECENT_STEPS * (6 + 2))
    assert np.array_equal(x[0, :RECENT_STEPS * 6], frames[6:31].reshape(-1))
    assert np.array_equal(x[0, RECENT_STEPS * 6:], actions[6:31].reshape(-1))
    with pytest.raises(ValueError, match="needs"):
        recent_input(episode, [10])


def test_activity_floor_makes_a_quiet_layer_1_dead():
    def activity(stds, constant=None):
        return {"temporal_std": stds, "temporal_std_ratio": [v / stds[0] for v in stds],
                "constant_target_channels": constant or [None] + [0.0] * (len(stds) - 1)}

    assert alive(activity([0.25, 0.08, 0.05])) == [True, True, True]
    # two_layer seed 2 of the committed report: a quiet layer 1 made layer 2 look 6x as active
    assert alive(activity([0.0165, 0.106])) == [False, True]
    assert alive(activity([0.25, ALIVE_STD_MIN * 0.9])) == [True, False]  # the floor holds above layer 1 too
    assert alive(activity([10.0, 0.1])) == [True, False]  # and the relative rule still: 1% of layer 1's
    assert alive(activity([0.25, 0.08], [None, 0.5])) == [True, False]  # half the target channels constant


def test_attention_gap_rule_needs_the_references_beaten():
    def row(gap, untrained, shuffled, switches=True):
        return {"specialisation": [{"max_gap": gap, "switches": switches}], "untrained": [{"max_gap": untrained}],
                "shuffled": [{"max_gap": shuffled}]}

    assert gap_verdict([row(0.3, 0.05, 0.02), row(0.25, 0.1, 0.01)])[0] == HOLDS
    assert gap_verdict([row(0.3, 0.2, 0.02)])[0] == OPEN  # beats it, but not twice over
    assert gap_verdict([row(0.1, 0.2, 0.02), row(0.1, 0.1, 0.3)])[0] == FAILS  # a random net does as well


def test_image_difference_rule_is_against_the_untrained_network():
    def row(trained, untrained):
        return {"image_difference": [0.5, trained], "image_difference_untrained": [0.2, untrained]}

    assert image_verdict([row(1.7, 0.5), row(1.7, 0.7)], [1, 1])[0] == HOLDS
    assert image_verdict([row(0.6, 0.6), row(0.7, 0.7)], [1, 1])[0] == FAILS  # no more different than untrained
    assert image_verdict([row(0.9, 0.6), row(1.7, 0.7)], [1, 1])[0] == OPEN  # above it, not twice over
    # the fixed threshold this replaces: 0.49-0.71 untrained passed "0.1 of their size"; equal is no pass
    assert image_verdict([row(0.5, 0.5)], [1])[0] == FAILS
    assert image_verdict([row(0.5, 0.0)], [1])[0] == OPEN  # an untrained network whose units are all alike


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


def test_changed_verdicts_name_the_rule_change_and_the_new(tmp_path, monkeypatch):
    from report import history

    junction = "table1: the top layer keeps which branch was taken (junction probe)"
    monkeypatch.setattr(history, "RULE_CHANGES", {
        "the top-layer state tells the track (per episode)": ("the top-layer state tells the track", "counted per episode"),
        "the change falls": ("the change falls", "an absolute floor too")})
    monkeypatch.setattr(history, "DROPPED", {junction: "8 merges per held-out set"})
    previous = tmp_path / "report.json"
    verdicts = [{"statement": "kept", "verdict": "holds"},
                {"statement": "the top-layer state tells the track", "verdict": "holds"},
                {"statement": "the change falls", "verdict": "holds"},
                {"statement": "gone", "verdict": "inconclusive"}, {"statement": junction, "verdict": "inconclusive"}]
    previous.write_text(json.dumps({"claims": [{"verdicts": verdicts}]}))
    claim = Claim(4, "t", "p")
    claim.verdicts = [("kept", "does not hold", ""), ("the top-layer state tells the track (per episode)", "holds", ""),
                      ("the change falls", "holds", ""), ("brand new", "holds", "")]
    lines = "\n".join(changed_verdicts(previous, [claim]))
    assert "kept: holds -> **does not hold** (same rule" in lines
    assert "(per episode): holds -> **holds** (counted per episode)" in lines  # unchanged verdict, changed rule
    assert "the change falls: holds -> **holds** (an absolute floor too)" in lines  # restated under the same words
    assert "brand new: **holds** (new)" in lines and "(dropped) gone: was inconclusive\n" in lines + "\n"
    assert f"(dropped) {junction}: was inconclusive (8 merges per held-out set" in lines
    # A previous report that already judged by the new rules (its JSON lists them, or it has the new statement
    # under a new wording) lists no rule change again, and drops nothing it has.
    verdicts = [{"statement": "the top-layer state tells the track (per episode)", "verdict": "holds"},
                {"statement": "the change falls", "verdict": "holds"}]
    previous.write_text(json.dumps({"claims": [{"verdicts": verdicts}], "rule_changes": ["the change falls"]}))
    claim.verdicts = claim.verdicts[1:3]
    assert changed_verdicts(previous, [claim]) == ["No verdict changed."]
    assert "nothing to compare" in changed_verdicts(tmp_path / "missing.json", [claim])[0]
