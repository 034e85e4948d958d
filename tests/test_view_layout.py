"""The shipped Foxglove layout is the one groundstation.view_layout builds, and names only
topics the scene writes."""

from __future__ import annotations

import json

from groundstation.view_foxglove import AGENT_PLOT, PROTOBUF_TOPICS, SWARM_PLOT
from groundstation.view_layout import layout_json
from tests.conftest import REPO

SHIPPED = REPO / "deploy" / "foxglove" / "formation-layout.json"


def test_shipped_layout_is_the_generated_one():
    assert SHIPPED.read_text() == layout_json(), (
        "regenerate: python -m groundstation.view_layout > deploy/foxglove/formation-layout.json")


def test_layout_names_only_scene_topics():
    text = json.loads(SHIPPED.read_text())
    three_dee = text["content"]["items"][0]["content"]
    assert three_dee["panelType"] == "ThreeDee"
    assert set(three_dee["config"]["topics"]) <= set(PROTOBUF_TOPICS)
    plots = [item["content"] for item in text["content"]["items"][1]["content"]["items"]]
    topics = {path["value"].split(".")[0] for p in plots for path in p["config"]["paths"]}
    agents = {AGENT_PLOT.format(i) for i in range(8)}
    assert topics == agents | {SWARM_PLOT}
