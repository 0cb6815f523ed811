"""The shipped Foxglove layout, and the attachments/metadata verbs on a real run."""

from __future__ import annotations

import json
import re

import pytest

from tools.cli import main
from tools.foxglove.main_layout import LAYOUT_PATH, render
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.reader import open_log
from tools.logtools.signals import resolve_signal


@pytest.fixture(scope="module")
def bumps(tmp_path_factory):
    out = tmp_path_factory.mktemp("layout") / "sb.mcap"
    return run_scenario(RunRequest(scenario="speed-bumps", duration_s=0.05, out=out)).log_path


def test_shipped_layout_is_the_generated_one():
    assert LAYOUT_PATH.read_text() == render(), "python -m tools.foxglove.main_layout > layout.json"


def _paths(doc) -> list[str]:
    out = []
    for cfg in doc["configById"].values():
        out += [p["value"] for p in cfg.get("paths", [])]
    return out


def test_every_layout_path_names_a_field_of_a_logged_channel(bumps):
    doc = json.loads(LAYOUT_PATH.read_text())
    paths = _paths(doc)
    assert len(paths) > 30
    with open_log(bumps) as log:
        topics = log.topics()
        for p in paths:  # Foxglove syntax a.b[2].@abs -> the tools' a.b.2
            dotted = re.sub(r"\[(\d+)\]", r".\1", re.sub(r"\.@\w+$", "", p))
            resolve_signal(dotted, topics)  # raises on an unknown topic or field
        for cfg in doc["configById"].values():
            for t in cfg.get("topics", {}):
                assert t in topics, t
        assert doc["configById"]["RosOut!log"]["topicToRender"] in topics


def test_layout_verb_prints_and_refuses_to_overwrite(tmp_path, capsys):
    assert main(["log", "layout"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(LAYOUT_PATH.read_text())
    out = tmp_path / "l.json"
    assert main(["log", "layout", "-o", str(out)]) == 0
    assert main(["log", "layout", "-o", str(out)]) == 2


def test_attachments_list_and_extract_the_dbc(bumps, tmp_path, capsys):
    assert main(["log", "attachments", str(bumps)]) == 0
    assert "wheelleg.dbc" in capsys.readouterr().out
    assert main(["log", "attachments", str(bumps), "--extract", "wheelleg.dbc",
                 "-o", str(tmp_path)]) == 0
    assert (tmp_path / "wheelleg.dbc").read_text().startswith("VERSION")
    assert main(["log", "attachments", str(bumps), "--extract", "nope"]) == 2
    assert main(["log", "attachments", str(bumps), "--all", "-o", str(tmp_path)]) == 2  # exists


def test_metadata_prints_the_run_record(bumps, capsys):
    assert main(["log", "metadata", str(bumps), "--name", "run", "--json"]) == 0
    run = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["run"]
    assert run["scenario"] == "speed-bumps" and run["sim_epoch_ns"] == "1767225600000000000"
    assert main(["log", "metadata", str(bumps), "--name", "nope"]) == 2
