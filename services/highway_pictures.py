"""Pictures of highway failures a driving engineer reads: annotated frame strips.

* ``render_strip``: an episode replayed from its start, one frame per decision (and the frame of
  the contact), each cropped to the system under test and the adversary, with both speeds and
  the gap in its title, a 10 m scale bar, the contact marked with a red ring, and the
  assessment (who is responsible, the rule, the criticality metrics) under the last frame.

A campaign's gallery page (one strip per failure mode) is learner/campaign/gallery.py.
"""
from __future__ import annotations

import math
import os
from typing import Any, Callable, Sequence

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
                 title: str | None = None, *, body: Callable[[Any], Any], action_names: Sequence[str]) -> dict[str, Any]:
    """Replay ``steps`` ((action, seed)) of ``sim`` (a HighwayScenario) from ``start`` (a cell, or None:
    the scene of ``begin_seed``) and save the annotated strip as PNG. ``body`` (a car as RSS sees it)
    and ``action_names`` are the scenario's own, given by it (this module draws, it does not simulate)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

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
        contact, label = None, f"t = {k + 1} s  {action_names[action]}"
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


def _assessment_text(info: dict[str, Any], width: int = 140) -> str:
    """The assessment under the strip, its verdict wrapped at ``width`` characters (the rule may name both cars' breaches)."""
    import textwrap

    a = info["assessment"]
    lines = [*textwrap.wrap(f"{info['mode']}: responsible {a['responsible']} - {a['rule']}", width),
             f"dangerous from {a['blame_time_s']} s, rule broken at {a['rule_broken_at_s']} s, contact at {a['time_s']} s",
             f"min distance {a['min_distance_m']} m, min TTC {a['min_ttc_s']} s, required deceleration "
             f"{a['required_deceleration_mps2']} m/s^2, impact speed {a['impact_speed_mps']} m/s"]
    return "\n".join(lines)
