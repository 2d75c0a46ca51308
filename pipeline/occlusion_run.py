"""The Blender side of an occlusion target: render candidate drops' masks, calibrate once,
and hand ``generate_dataset`` the kept candidate of every drop (the rule is in
``pipeline/core/targets/occlusion_target.py``).

A candidate costs its physics and its mask pass (the single-pass amodal render and a
1-sample Object Index render, through the renderer's own ``label_passes`` and
``annotate_view``, so its counts are the kept image's);
the photoreal render runs for the kept candidate only. The calibration's drops and
prediction are kept in ``DIR/occlusion.json`` (written atomically), so a resumed run or
another shard in the same folder reads them instead of rendering them again.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from .core.base.fileio import read_json
from .core.config.config import ConfigError, SceneConfig
from .core.folder.layout import SPLITS, record_ids, record_path
from .core.scene.plan import calibration_drops, candidate_jobs, group_choices
from .core.scene.sampling import sample_view
from .core.targets.occlusion_calibration import CALIBRATION_NAME, calibration_key, read_calibration, write_calibration
from .core.targets.occlusion_effects import image_stats
from .core.targets.occlusion_report import report_reached
from .core.targets.occlusion_target import bin_counts, choose_group, largest_gap, predict, refusal, shares_of

__all__ = ["CALIBRATION_NAME", "CandidateMasks", "evaluate_drop", "Chooser", "dataset_counts"]

@dataclass
class CandidateMasks:
    """One candidate drop judged by its masks.

    Attributes:
        counts: (3,) instances per occlusion bin over all views of the drop.
        stats: per view, ``occlusion_effects.image_stats`` of its annotations.
        seconds: {"physics": s, "masks": s}.
        settled: the drop's ``physics.SettledDrop``: a kept candidate's photoreal render
            starts from it instead of simulating the drop again.
    """

    counts: np.ndarray
    stats: list
    seconds: dict
    settled: object = None


def evaluate_drop(cfg: SceneConfig, libraries: dict, jobs: list, scene=None) -> CandidateMasks:
    """Build, drop and settle ``jobs``' drop (its views), and annotate every view from its mask
    pass alone, with the same annotation code as a rendered image."""
    from .blender.physics import settled_drop
    from .blender.scene import object_poses, place_camera
    from .views import annotate_view, build_and_drop, label_passes

    t0 = time.perf_counter()
    spec, built, settle = build_and_drop(cfg, libraries, jobs[0], scene)
    settled = settled_drop(built, settle)  # before the label renders write evaluated matrices back
    t1 = time.perf_counter()
    rates, stats = [], []
    for n, job in enumerate(jobs):
        if n:
            spec = sample_view(cfg, libraries[job.split], job)
            place_camera(built, spec.camera)
        ids, _, keys, amodal = label_passes(cfg, spec.camera, built)
        anns = annotate_view(cfg, spec, object_poses(built), job, ids, keys, amodal)
        rates += [a["occlude_rate"] for a in anns]
        stats.append(image_stats(anns, np.asarray(spec.camera.R_world_from_cam), spec.camera.position))
    edges = (cfg.occlusion.edges.lo, cfg.occlusion.edges.hi)
    return CandidateMasks(counts=bin_counts(rates, edges), stats=stats,
                          seconds={"physics": t1 - t0, "masks": time.perf_counter() - t1}, settled=settled)


def dataset_counts(out_dir: str, edges) -> np.ndarray:
    """(3,) instances per bin over every finished image's record in ``out_dir``."""
    rates = []
    for split in SPLITS:
        for image_id in sorted(record_ids(out_dir, split)):
            rates += [a["occlude_rate"] for a in read_json(record_path(out_dir, split, image_id))["annotations"]]
    return bin_counts(rates, edges)


class Chooser:
    """One run's occlusion target: calibrated (or refused) on construction, before any photoreal render.

    Raises:
        ConfigError: the target is predicted to miss by more than ``occlusion.tolerance``, or
            ``DIR/occlusion.json`` is damaged or was edited since it was written
            (``occlusion_calibration.read_calibration``; exit 2, nothing written).
    """

    def __init__(self, cfg: SceneConfig, libraries: dict, out_dir: str, scene=None, log=print):
        self.cfg, self.libraries, self.scene, self.log = cfg, libraries, scene, log
        oc = cfg.occlusion
        self.target = tuple(oc.target)
        self.evaluated, self.seconds = 0, {"physics": 0.0, "masks": 0.0}
        self.info = {}  # image id -> image["occlusion"] of the kept candidate
        self.out_dir, self.so_far = out_dir, np.zeros(3, dtype=np.int64)
        path = os.path.join(out_dir, CALIBRATION_NAME)
        saved = read_calibration(out_dir, cfg)  # checked and unedited, before anything renders
        if saved is not None:
            pool = np.asarray(saved, dtype=float)
            self.log(f"occlusion: the calibration in {path} ({len(pool)} drops) is this preset's; reusing it")
        else:
            t = time.perf_counter()
            pool = np.array([self._evaluate(d).counts for d in calibration_drops(cfg)], dtype=float)
            self.log(f"occlusion: calibrated on {len(pool)} mask-only drops in {time.perf_counter() - t:.0f} s")
        self.pool = pool
        self.prediction = predict(pool, self.target, oc.candidates, oc.group)
        self.log(f"occlusion: target {self._fmt(self.target)}, without a target {self._fmt(self.prediction.untargeted)}, "
                 f"predicted {self._fmt(self.prediction.predicted)} with {oc.candidates} candidates per drop in groups "
                 f"of {oc.group} ({100 * self.prediction.changed:.0f} % of the drops changed)")
        if largest_gap(self.prediction.predicted, self.target) > oc.tolerance:
            more = sorted({min(64, oc.candidates * 2), min(64, oc.candidates * 3)} - {oc.candidates})
            reach = {k: predict(pool, self.target, k, oc.group).predicted for k in more}
            raise ConfigError(refusal(self.target, self.prediction, oc.candidates, oc.tolerance, reach))

    @staticmethod
    def _fmt(shares) -> str:
        return " / ".join(f"{x:.1f}" for x in shares) + " %"

    def save(self, out_dir: str) -> None:
        """Keep the calibration in the dataset folder (call while holding it)."""
        write_calibration(out_dir, {"config": calibration_key(self.cfg), "pool": self.pool.astype(int).tolist(),
                                    "target": list(self.target), "prediction": self.prediction.to_json()})

    def _evaluate(self, jobs: list) -> CandidateMasks:
        result = evaluate_drop(self.cfg, self.libraries, jobs, self.scene)
        self.evaluated += 1
        for k, v in result.seconds.items():
            self.seconds[k] += v
        return result

    def chosen_drops(self, jobs: list, todo: list):
        """The kept candidate of every drop of ``todo``, in plan order: (its jobs of ``todo``,
        its ``physics.SettledDrop``) per drop, so its photoreal render need not settle it again.

        Every drop of a group that holds a job of ``todo`` is judged (``jobs``, the run's
        plan or shard, holds whole groups), so a resumed run chooses as the first run did,
        and the kept candidate was always judged in this process.
        """
        todo_ids = {j.image_id for j in todo}
        oc = self.cfg.occlusion
        self.so_far = dataset_counts(self.out_dir, (oc.edges.lo, oc.edges.hi))  # the finished images, repaired
        for group in group_choices(jobs):
            if not any(j.image_id in todo_ids for drop in group for j in drop):
                continue
            t = time.perf_counter()
            judged = [[self._evaluate(candidate_jobs(drop, c)) for c in range(self.cfg.occlusion.candidates)]
                      for drop in group]
            choice = choose_group([[c.counts for c in cands] for cands in judged], self.target)
            self.log(f"occlusion: group {group[0][0].group}: {len(group)} drops x {self.cfg.occlusion.candidates} "
                     f"candidates judged in {time.perf_counter() - t:.0f} s; kept candidates {choice}")
            for drop, cands, c in zip(group, judged, choice):
                for v, job in enumerate(drop):
                    self.info[job.image_id] = {"group": job.group, "view": job.view, "candidate": c,
                                               "candidates": [x.counts.tolist() for x in cands],
                                               "untargeted": cands[0].stats[v]}
                left = [job for job in candidate_jobs(drop, c) if job.image_id in todo_ids]
                if left:
                    yield left, cands[c].settled

    def recorded_jobs(self, out_dir: str, jobs: list) -> list:
        """``jobs`` with each finished image's kept candidate (its record says which), so that
        a resumed run's repair regenerates the models that image was rendered with."""
        out = []
        for job in jobs:
            path = record_path(out_dir, job.split, job.image_id)
            try:
                c = int(read_json(path)["image"]["occlusion"]["candidate"]) if os.path.exists(path) else 0
            except (OSError, ValueError, KeyError, TypeError):
                c = 0  # a damaged record: the repair re-renders it anyway
            out.append(candidate_jobs([job], c)[0] if 0 <= c < self.cfg.occlusion.candidates else job)
        return out

    def note(self, result) -> str:
        """Put the kept candidate's choice into an image's record (before it is written);
        returns the line of the distribution so far against the target (the panel shows it)."""
        result.record["image"]["occlusion"] = self.info[result.record["image"]["id"]]
        oc = self.cfg.occlusion
        self.so_far = self.so_far + bin_counts([a["occlude_rate"] for a in result.record["annotations"]],
                                               (oc.edges.lo, oc.edges.hi))
        return (f"occlusion so far: {self._fmt(shares_of(self.so_far))} over {int(self.so_far.sum())} instances "
                f"(target {self._fmt(self.target)})")

    def report(self, out_dir: str, whole: bool, reused: int = 0) -> None:
        """Print target, reached and difference per bin over the dataset folder
        (``occlusion_report.report_reached``: a whole dataset that misses by more than the
        tolerance fails, exit 1; a shard only reports), and what judging cost.

        Args:
            reused: kept drops whose photoreal render started from their judged, settled state.
        """
        self.log(f"occlusion: {self.evaluated} candidate drops judged by their masks "
                 f"(physics {self.seconds['physics']:.0f} s, masks {self.seconds['masks']:.0f} s); "
                 f"{reused} kept drops rendered from the state their judging settled, without a second physics run")
        oc = self.cfg.occlusion
        report_reached(self.cfg, dataset_counts(out_dir, (oc.edges.lo, oc.edges.hi)), whole, self.log)
