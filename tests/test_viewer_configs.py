"""The shipped RViz config and Foxglove layout parse and show /formation/markers in frame world."""
import json

import yaml

from conftest import CONFIG


def test_rviz_config_shows_the_markers_in_the_world_frame():
    cfg = yaml.safe_load((CONFIG / "formation.rviz").read_text())
    vm = cfg["Visualization Manager"]
    assert vm["Global Options"]["Fixed Frame"] == "world"
    arrays = [d for d in vm["Displays"] if d["Class"] == "rviz_default_plugins/MarkerArray"]
    assert [d["Topic"]["Value"] for d in arrays] == ["/formation/markers"]
    assert set(arrays[0]["Namespaces"]) == {"agents", "labels", "edges", "target"}


def test_foxglove_layout_references_only_panels_it_defines():
    layout = json.loads((CONFIG / "foxglove_layout.json").read_text())
    panels = layout["configById"]

    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    three_d = panels["3D!formation"]
    assert three_d["followTf"] == "world" and three_d["topics"]["/formation/markers"]["visible"]
