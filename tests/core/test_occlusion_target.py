"""The occlusion target's pure core: config section, candidate seeds, the group choice and its prediction."""

import dataclasses

import numpy as np
import pytest

from pipeline.core.annotation.occlusion import dataset_bin_counts
from pipeline.core.config.config import ConfigError, SceneConfig, config_from_dict, config_to_dict, dump_toml
from pipeline.core.scene.plan import calibration_drops, candidate_jobs, group_choices, group_drops, plan_images, shard_jobs
from pipeline.core.targets.occlusion_target import (bin_counts, choose_group, deviations, largest_gap, miss_line, predict,
                                            refusal, shares_of)

PAPER = (43.50, 33.69, 22.81)


def _cfg(**occlusion):
    return config_from_dict({"output": {"num_train": 30, "num_val": 10, "seed": 5}, "occlusion": occlusion})


def _drops(rng, n, k=1):
    """(n, k, 3) bin counts of drops whose shares vary like the vita_simdata preset's (about 52 / 20 / 28 %)."""
    return np.array([rng.multinomial(17, rng.dirichlet(np.array([52.0, 20.0, 28.0]) / 4))
                     for _ in range(n * k)]).reshape(n, k, 3)


def test_the_section_round_trips_and_refuses_bad_targets():
    cfg = _cfg(target=list(PAPER), candidates=6)
    assert cfg.occlusion.target == PAPER
    assert config_from_dict(config_to_dict(cfg)) == cfg
    assert "[occlusion]" in dump_toml(cfg) and SceneConfig().occlusion.target == ()
    for bad, words in (([50, 50], "expected 3 percentages"), ([50, 30, 30], "add up to 110"),
                       ([120, -10, -10], "occlusion.target"), ("43,33,22", "occlusion.target")):
        with pytest.raises(ConfigError, match=words):
            _cfg(target=bad)
    with pytest.raises(ConfigError, match="occlusion.edges: the low|medium edge 0.5 must be below"):
        _cfg(edges=[0.5, 0.5])


def test_without_a_target_the_plan_and_its_shards_are_unchanged():
    off, on = plan_images(_cfg()), plan_images(_cfg(target=list(PAPER), group=4))
    assert all(j.group == 0 for j in off)
    assert [dataclasses.replace(j, group=0) for j in on] == off  # the target changes no seed
    assert shard_jobs(off, 2, 3) == [j for j in off if (j.drop - 1) % 3 == 1]
    # With a target a shard takes whole groups: drops 5-8, 17-20, ... for shard 2 of 3.
    two = shard_jobs(on, 2, 3)
    assert sorted({j.drop for j in two}) == [5, 6, 7, 8, 17, 18, 19, 20, 29, 30, 31, 32]
    assert [len(g) for g in group_choices(on)] == [4] * 10
    assert sorted(j.image_id for k in (1, 2, 3) for j in shard_jobs(on, k, 3)) == [j.image_id for j in on]


def test_candidate_zero_is_the_drop_itself_and_the_others_have_their_own_seeds():
    cfg = _cfg(target=list(PAPER)).replace(camera={"views_per_scene": 2})
    drop = group_drops(plan_images(cfg))[3]
    assert candidate_jobs(drop, 0) == drop
    seeds = {tuple((j.drop_seed, j.seed) for j in candidate_jobs(drop, c)) for c in range(6)}
    assert len(seeds) == 6
    one = candidate_jobs(drop, 2)
    assert [(j.image_id, j.view, j.drop) for j in one] == [(j.image_id, j.view, j.drop) for j in drop]
    assert one[1].seed != one[1].drop_seed and one[0].seed == one[0].drop_seed
    pool = calibration_drops(cfg)
    assert len(pool) == cfg.occlusion.calibration_drops and all(len(d) == 2 for d in pool)
    image_seeds = {j.drop_seed for j in plan_images(cfg)}
    assert not image_seeds & {d[0].drop_seed for d in pool}
    assert calibration_drops(cfg) == pool  # pure


def test_bin_counts_bin_as_the_checker_does():
    rates = np.random.default_rng(0).uniform(0, 1, 500).tolist() + [0.0, 0.2, 0.5, 1.0]
    assert bin_counts(rates).tolist() == list(dataset_bin_counts(rates).values())
    assert bin_counts([0.1, 0.3, 0.35, 0.9], edges=(0.32, 0.6)).tolist() == [2, 1, 1]


def test_the_group_choice_meets_the_target_and_keeps_candidate_zero_when_it_already_does():
    # Two drops whose candidates 0 pool exactly to 50 / 25 / 25: nothing changes.
    counts = [np.array([[5, 3, 2], [9, 0, 1]]), np.array([[5, 2, 3], [0, 9, 1]])]
    assert choose_group(counts, (50, 25, 25)) == [0, 0]
    assert choose_group(counts, (45, 45, 10)) == [1, 1]
    rng = np.random.default_rng(3)
    groups = _drops(rng, 8 * 15, 6).reshape(15, 8, 6, 3)
    kept = [g[i, c] for g in groups for i, c in enumerate(choose_group(g, PAPER))]
    untargeted = groups[:, :, 0].reshape(-1, 3)
    assert largest_gap(shares_of(untargeted), PAPER) > 8
    assert largest_gap(shares_of(kept), PAPER) < 1.5
    # Exact: no single change of one drop brings a group's deviation nearer zero.
    g = groups[0]
    choice = choose_group(g, PAPER)
    best = (deviations(np.array([g[i, c] for i, c in enumerate(choice)]), PAPER).sum(axis=0) ** 2).sum()
    for i in range(8):
        for c in range(6):
            other = list(choice)
            other[i] = c
            assert (deviations(np.array([g[j, x] for j, x in enumerate(other)]), PAPER).sum(axis=0) ** 2).sum() \
                >= best - 1e-9


def test_the_choice_of_a_group_does_not_depend_on_the_others():
    rng = np.random.default_rng(4)
    groups = _drops(rng, 8 * 4, 4).reshape(4, 8, 4, 3)
    alone = [choose_group(g, PAPER) for g in groups]
    backwards = [choose_group(g, PAPER) for g in groups[::-1]][::-1]
    assert alone == backwards


def test_the_prediction_matches_what_fresh_groups_reach_and_refuses_the_unreachable():
    rng = np.random.default_rng(5)
    pool = _drops(rng, 40)[:, 0]
    pred = predict(pool, PAPER, candidates=6, group=8)
    assert largest_gap(pred.predicted, PAPER) < 1.5 and 0 < pred.changed < 1
    fresh = _drops(rng, 8 * 15, 6).reshape(15, 8, 6, 3)
    kept = [g[i, c] for g in fresh for i, c in enumerate(choose_group(g, PAPER))]
    assert largest_gap(shares_of(kept), pred.predicted) < 2.5
    far = predict(pool, (0, 0, 100), candidates=6, group=8)
    assert largest_gap(far.predicted, (0, 0, 100)) > 40
    text = refusal((0, 0, 100), far, 6, 3.0, {12: far.predicted})
    assert "occlusion.target 0.0 / 0.0 / 100.0 %" in text and "objects.count" in text
    assert "occlusion.candidates = 12" in text
    assert miss_line(PAPER, PAPER, 3.0, 100) is None
    assert "missed" in miss_line(PAPER, (50, 30, 20), 3.0, 100)


def test_layers_count_what_lies_in_front_and_cycles_do_not_pile_up():
    from pipeline.core.targets.occlusion_effects import image_stats, summarize

    # 1 hides 2, 2 hides 3; 4 and 5 hide each other (the depth order puts 4 in front).
    anns = [{"id": 1, "order": 1, "occluded_by": [], "family": "can", "visible_area": 10},
            {"id": 2, "order": 2, "occluded_by": [1], "family": "can", "visible_area": 6},
            {"id": 3, "order": 3, "occluded_by": [2], "family": "box", "visible_area": 2},
            {"id": 4, "order": 4, "occluded_by": [5], "family": "box", "visible_area": 7},
            {"id": 5, "order": 5, "occluded_by": [4], "family": "box", "visible_area": 5}]
    tilt = np.deg2rad(10.0)
    R = np.array([[1, 0, 0], [0, -np.cos(tilt), np.sin(tilt)], [0, -np.sin(tilt), -np.cos(tilt)]])
    s = image_stats(anns, R, (0.0, 0.0, 0.8))
    assert s["layers"] == {"1": 2, "2": 2, "3": 1} and s["families"] == {"box": 3, "can": 2}
    assert s["camera_tilt_deg"] == pytest.approx(10.0) and s["visible_px"] == 30
    m = summarize([s, s])
    assert m["instances_per_image"] == 5 and m["layer_shares"]["1"] == 40.0 and m["visible_px_per_instance"] == 6
