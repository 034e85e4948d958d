"""The Foxglove layout for the swarm's scene (deploy/foxglove/formation-layout.json), built with
foxglove-sdk's layout types: a 3D panel in the `world` frame with every scene topic on, and
plots of the swarm's bearing error and each agent's error, solve time and deadline misses.

`python -m groundstation.view_layout [N]` prints it for agents 0..N-1 (default 8).
"""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

from groundstation.view_foxglove import (
    AGENT_PLOT,
    ARENA,
    BEARINGS,
    GHOST,
    POSES,
    SWARM_PLOT,
    TRAJECTORIES,
    VEHICLES,
    WORLD,
)

SCENE_TOPICS = (VEHICLES, BEARINGS, GHOST, TRAJECTORIES, ARENA)


def three_dee() -> fl.ThreeDeePanel:
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        t: fl.BaseRendererSceneUpdateTopicSettings(visible=True) for t in SCENE_TOPICS}
    topics[POSES] = fl.BaseRendererPosesTopicSettings(visible=False)
    return fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf=WORLD, follow_mode="follow-none", topics=topics,
        camera_state=fl.ThreeDeeCameraState(distance=14.0, phi=55.0, target=(0.0, 0.0, 2.0),
                                            theta_offset=45.0, perspective=True)))


def plot(title: str, paths: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=value, label=label) for value, label in paths],
        show_legend=True, is_synced=True))


def layout(n_agents: int = 8) -> fl.Layout:
    agents = [AGENT_PLOT.format(i) for i in range(n_agents)]
    plots = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=plot("swarm bearing error [deg]", [
            (f"{SWARM_PLOT}.bearing_error_deg", "swarm")])),
        fl.SplitItem(content=plot("agent bearing error [deg]", [
            (f"{a}.bearing_error_deg", a.rsplit("/", 1)[-1]) for a in agents])),
        fl.SplitItem(content=plot("solve time [ms]", [
            (f"{a}.solve_ms", a.rsplit("/", 1)[-1]) for a in agents])),
        fl.SplitItem(content=plot("deadline misses", [
            (f"{a}.deadline_misses", a.rsplit("/", 1)[-1]) for a in agents])),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three_dee()), fl.SplitItem(content=plots)]))


def layout_json(n_agents: int = 8) -> str:
    return json.dumps(json.loads(layout(n_agents).to_json()), indent=1) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json(int(sys.argv[1]) if len(sys.argv) > 1 else 8))
