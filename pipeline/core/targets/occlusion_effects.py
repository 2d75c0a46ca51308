"""What choosing drops for an occlusion target changes besides occlusion.

Each image of a targeted run records the same figures for its untargeted drop (candidate
0, measured on its mask pass; ``image["occlusion"]["untargeted"]``), so one dataset shows
targeted against untargeted on the same preset: instances per image, family shares,
visible area per instance, camera height and tilt, and objects per layer (layer 1: nothing
lies in front of the object; layer n: an object of layer n - 1 hides part of it, counted
front to back in the depth order).
"""

from __future__ import annotations

import numpy as np

__all__ = ["image_stats", "summarize", "format_effects"]


def _layers(anns: list) -> list[int]:
    """Each annotation's layer: 1 + the deepest layer among those hiding it, taken front to back
    by ``order`` (the depth order, which breaks the cycles of objects hiding each other)."""
    ids = {a["id"]: i for i, a in enumerate(anns)}
    rank = [a.get("order", i + 1) for i, a in enumerate(anns)]
    layer = [1] * len(anns)
    for i in sorted(range(len(anns)), key=lambda k: rank[k]):
        front = [ids[b] for b in anns[i].get("occluded_by", ()) if b in ids and rank[ids[b]] < rank[i]]
        layer[i] = 1 + max((layer[j] for j in front), default=0)
    return layer


def image_stats(annotations: list, cam_R_world_from_cam, cam_position) -> dict:
    """One image's figures: {instances, families {name: n}, visible_px (sum), camera_height_m,
    camera_tilt_deg, layers {layer: n}} from its annotation records and camera pose."""
    R = np.asarray(cam_R_world_from_cam, dtype=float)
    axis = R[:, 2]  # the optical axis in the world (camera z looks forward)
    tilt = float(np.degrees(np.arccos(np.clip(-axis[2] / np.linalg.norm(axis), -1.0, 1.0))))
    fams, layers = {}, {}
    for a in annotations:
        fams[a.get("family", "?")] = fams.get(a.get("family", "?"), 0) + 1
    for n in _layers(annotations):
        layers[str(n)] = layers.get(str(n), 0) + 1
    return {"instances": len(annotations), "families": dict(sorted(fams.items())),
            "visible_px": int(sum(int(a.get("visible_area", 0)) for a in annotations)),
            "camera_height_m": round(float(np.asarray(cam_position, dtype=float)[2]), 6),
            "camera_tilt_deg": round(tilt, 4), "layers": dict(sorted(layers.items(), key=lambda kv: int(kv[0])))}


def summarize(stats: list) -> dict:
    """Mean figures over images' :func:`image_stats`: instances per image, family shares (%),
    visible px per instance, mean camera height and tilt, share of instances per layer (%)."""
    if not stats:
        return {}
    n = sum(s["instances"] for s in stats)
    fams, layers = {}, {}
    for s in stats:
        for k, v in s["families"].items():
            fams[k] = fams.get(k, 0) + v
        for k, v in s["layers"].items():
            layers[k] = layers.get(k, 0) + v
    return {"images": len(stats), "instances_per_image": n / len(stats),
            "family_shares": {k: 100.0 * v / max(n, 1) for k, v in sorted(fams.items())},
            "visible_px_per_instance": sum(s["visible_px"] for s in stats) / max(n, 1),
            "camera_height_m": float(np.mean([s["camera_height_m"] for s in stats])),
            "camera_tilt_deg": float(np.mean([s["camera_tilt_deg"] for s in stats])),
            "layer_shares": {k: 100.0 * v / max(n, 1) for k, v in sorted(layers.items(), key=lambda kv: int(kv[0]))}}


def format_effects(targeted: dict, untargeted: dict) -> list[str]:
    """Text lines: each figure targeted against untargeted (two :func:`summarize` results)."""
    def row(label, a, b, unit=""):
        return f"  {label:<34} targeted {a:9.2f}{unit}  untargeted {b:9.2f}{unit}  difference {a - b:+8.2f}"

    lines = [row("instances per image", targeted["instances_per_image"], untargeted["instances_per_image"]),
             row("visible px per instance", targeted["visible_px_per_instance"],
                 untargeted["visible_px_per_instance"]),
             row("camera height (m)", targeted["camera_height_m"], untargeted["camera_height_m"]),
             row("camera tilt (deg)", targeted["camera_tilt_deg"], untargeted["camera_tilt_deg"])]
    for key, label in (("family_shares", "family"), ("layer_shares", "layer")):
        for k in sorted(set(targeted[key]) | set(untargeted[key]), key=lambda x: (len(x), x)):
            lines.append(row(f"{label} {k} (% of instances)", targeted[key].get(k, 0.0), untargeted[key].get(k, 0.0)))
    return lines
