"""Pictures of highway failures a driving engineer reads: frame strips and a gallery page per campaign.

* ``render_strip``: an episode replayed from its start, one frame per decision (and the frame of
  the contact), each cropped to the system under test and the adversary, with both speeds and
  the gap in its title, a 10 m scale bar, the contact marked with a red ring, and the
  assessment (who is responsible, the rule, the criticality metrics) under the last frame.
* ``gallery`` (``python -m mfrl.services.highway_pictures RESULT.json --out DIR``): every
  confirmed failure of a campaign's result replayed in the high fidelity with fresh seeds (how
  often it recurs: its likelihood, with a Wilson 95% interval), grouped by failure mode; one
  strip per mode (its most likely failure) and ``DIR/index.md`` with each one's assessment.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

SCALE_M = 10.0  # the scale bar's length [m]


def _frame(env: Any) -> tuple[np.ndarray, Any]:
    """The rendered frame and the surface that maps road coordinates to its pixels."""
    from highway_env.envs.common.graphics import EnvViewer

    u = env.unwrapped
    if u.viewer is None:
        u.viewer = EnvViewer(u)
        u.viewer.enabled = True  # highway-env turns drawing off under SDL's dummy driver; offscreen it works
    u.viewer.observer_vehicle = u.ego  # centre the picture on the system under test
    img = env.render()
    return img, u.viewer.sim_surface


def _crop(img: np.ndarray, surface: Any, cars: list[Any], margin_m: float = 15.0) -> tuple[np.ndarray, int]:
    """The frame cut to the cars' span along the road (plus a margin), all lanes kept; and the left edge."""
    xs = [surface.pos2pix(float(c.position[0]), float(c.position[1]))[0] for c in cars]
    pad = surface.pix(margin_m)
    left, right = max(min(xs) - pad, 0), min(max(xs) + pad, img.shape[1])
    return img[:, left:right], left


def render_strip(sim: Any, start: Any, steps: Sequence[tuple[int, int]], begin_seed: int, path: str,
                 title: str | None = None) -> dict[str, Any]:
    """Replay ``steps`` ((action, seed)) of ``sim`` (a HighwayScenario) from ``start`` (a cell, or None:
    the scene of ``begin_seed``) and save the annotated strip as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from mfrl.services.highway import ACTION_NAMES, body

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    scene = sim.make_scene(start, begin_seed)
    sim.scene = scene
    env = sim._make_env(scene, begin_seed, render=True)
    u = env.unwrapped
    frames, transitions = [], []

    lanes = len(u.road.network.graph["0"]["1"])

    def snap(label: str, contact: tuple[float, float] | None = None) -> None:
        img, surface = _frame(env)
        e, a = body(u.ego), body(u.vehicle)
        crop, left = _crop(img, surface, [u.ego, u.vehicle])
        top = max(surface.pos2pix(0.0, -3.0)[1], 0)
        bottom = min(surface.pos2pix(0.0, lanes * 4.0 - 1.0)[1], crop.shape[0])
        gap = max(abs(a.x - e.x) - (e.length + a.length) / 2, 0.0)
        ring = None
        if contact is not None:
            px, py = surface.pos2pix(*contact)
            ring = (px - left, py - top, surface.pix(3.0))
        frames.append({"img": crop[top:bottom], "label": f"{label}   ego {math.hypot(e.vx, e.vy):.1f} m/s, adversary "
                                                         f"{math.hypot(a.vx, a.vy):.1f} m/s, gap along the road {gap:.1f} m",
                       "scale": surface.pix(SCALE_M), "ring": ring})

    snap("t = 0 s  start")
    for k, (action, seed) in enumerate(steps):
        sim._advance(u, action, seed, first=k == 0)
        t = sim._outcome(u)
        transitions.append(t)
        contact, label = None, f"t = {k + 1} s  {ACTION_NAMES[action]}"
        if "assessment" in t.info:
            hit = [v for v in u.road.vehicles if v is not u.ego and id(v) in u.road.monitors
                   and u.road.monitors[id(v)].frozen]
            if hit:  # where the two cars are in this frame (the impact has moved them on since)
                contact = ((u.ego.position[0] + hit[0].position[0]) / 2, (u.ego.position[1] + hit[0].position[1]) / 2)
            label += f"   CONTACT at {t.info['assessment']['time_s']:.1f} s"
        snap(label, contact)
        if t.terminal:
            break
    env.close()
    h = max(f["img"].shape[0] for f in frames)
    width = max(f["img"].shape[1] for f in frames)
    last = transitions[-1] if transitions else None
    note = _assessment_text(last.info) if last is not None and "assessment" in last.info else ""
    rows = len(frames) + (1 if note else 0)
    fig_w = max(width / 100, 9.0)
    fig, axes = plt.subplots(rows, 1, figsize=(fig_w, rows * (h / 100 * fig_w / max(width / 100, 1e-9) * 0.6 + 0.35)),
                             squeeze=False)
    for ax, f in zip(axes[:, 0], frames):
        ax.imshow(f["img"])
        ax.set_xlim(0, width)
        ax.set_axis_off()
        ax.set_title(f["label"], fontsize=8, loc="left")
        y0 = f["img"].shape[0] - 4
        ax.plot([6, 6 + f["scale"]], [y0, y0], color="white", lw=2)
        ax.text(6 + f["scale"] + 4, y0, f"{SCALE_M:g} m", fontsize=6, color="white", va="center")
        if f["ring"] is not None:
            x, y, r = f["ring"]
            ax.add_patch(Circle((x, y), radius=r, fill=False, color="red", lw=2))
    if note:
        ax = axes[-1, 0]
        ax.set_axis_off()
        ax.text(0, 1, note, fontsize=7, va="top", family="monospace", transform=ax.transAxes)
    fig.suptitle(title or f"highway {sim.scenario} ({sim.fidelity} fidelity, SUT {sim.sut}): adversary orange, "
                          "system under test green, traffic blue", fontsize=9)
    fig.subplots_adjust(left=0.01, right=0.99, top=1 - 0.5 / (rows * 1.0 + 1), bottom=0.01, hspace=0.6)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return {"path": path, "frames": len(frames), "transitions": transitions}


def _assessment_text(info: dict[str, Any]) -> str:
    a = info["assessment"]
    lines = [f"{info['mode']}: responsible {a['responsible']} - {a['rule']}",
             f"dangerous from {a['blame_time_s']} s, rule broken at {a['rule_broken_at_s']} s, contact at {a['time_s']} s",
             f"min distance {a['min_distance_m']} m, min TTC {a['min_ttc_s']} s, required deceleration "
             f"{a['required_deceleration_mps2']} m/s^2, impact speed {a['impact_speed_mps']} m/s"]
    return "\n".join(lines)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of k successes in n tries (95% by default)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(centre - half, 0.0), min(centre + half, 1.0)


def gallery(result_path: str, out: str, tries: int = 20) -> str:
    """One strip per failure mode of a campaign result (its most likely confirmed failure) and an index page."""
    from mfrl.learner.seeding import derived_seed
    from mfrl.services.highway import HighwayScenario

    result = json.loads(Path(result_path).read_text())
    fid = result["config"]["fidelities"][-1]
    options = {k: v for k, v in (fid.get("options") or {}).items() if k != "fidelity"}
    if fid.get("simulator") not in (None, "highway") and fid.get("remote") is None:
        raise ValueError(f"{result_path}: not a highway campaign")
    sim = HighwayScenario("high", **options)
    seed = int(result["seed"])
    reset = derived_seed(seed, "reset")
    start = result.get("initial_state") if result["config"].get("initial_state") is not None else None
    by_mode: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for n, f in enumerate(result["failures"], 1):
        if not f.get("plausible"):
            continue
        actions = [s["action"] for s in f["steps"]]
        hits, witness, info = 0, None, None
        for k in range(tries):
            sim.begin(start, reset)
            seeds = [derived_seed(seed, "gallery", *actions, k, i) for i in range(len(actions))]
            for a, z in zip(actions, seeds):
                t = sim.step(a, z)
                if t.terminal:
                    break
            sim.end()
            if t.failure:
                hits += 1
                witness, info = witness or seeds, info or t.info
        by_mode[info["mode"] if info else "not recurring"].append(
            {"failure": n, "actions": actions, "hits": hits, "tries": tries, "seeds": witness, "info": info})
    Path(out).mkdir(parents=True, exist_ok=True)
    lines = [f"# Failure gallery: {Path(result_path).name}", "",
             f"{sum(len(v) for v in by_mode.values())} confirmed failures of {result['algorithm']} (seed {seed}, "
             f"scenario {sim.scenario}, SUT {sim.sut}), each replayed {tries} times in the high fidelity with fresh "
             "seeds; one picture per failure mode, its most likely failure.", ""]
    for mode, items in sorted(by_mode.items()):
        best = max(items, key=lambda x: x["hits"])
        lo, hi = wilson(best["hits"], best["tries"])
        lines += [f"## {mode} ({len(items)} failures)", "",
                  f"Failure {best['failure']}: recurs in {best['hits']} of {best['tries']} replays "
                  f"(likelihood {best['hits'] / best['tries']:.2f}, 95% interval {lo:.2f}-{hi:.2f}).", ""]
        if best["info"] is not None:
            png = f"{mode}.png"
            render_strip(sim, start, list(zip(best["actions"], best["seeds"])), reset, str(Path(out) / png))
            a = best["info"]["assessment"]
            lines += [f"![{mode}]({png})", "", "| assessment | |", "| --- | --- |"]
            for key in ("responsible", "rule", "blame_time_s", "rule_broken_at_s", "time_s", "min_distance_m",
                        "min_ttc_s", "required_deceleration_mps2", "impact_speed_mps"):
                lines.append(f"| {key} | {a[key]} |")
            lines.append(f"| scene | {a['scene']} |")
            lines.append("")
    text = "\n".join(lines) + "\n"
    (Path(out) / "index.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="a gallery page of a highway campaign's failures, one picture per mode")
    p.add_argument("result", help="a campaign result (JSON)")
    p.add_argument("--out", required=True, help="directory for index.md and the pictures")
    p.add_argument("--tries", type=int, default=20, help="high-fidelity replays of each failure (its likelihood)")
    args = p.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    print(gallery(args.result, args.out, args.tries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
