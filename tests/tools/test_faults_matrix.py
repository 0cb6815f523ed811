"""The fault matrix as a CI test: one row per fault kind; an undetected fault is a red row.

Rows the firmware does not meet would be xfail(strict=True) with the reason in NOT_YET: each
turns the suite red the day the firmware starts meeting it. Today every row is met.
"""

from __future__ import annotations

import pytest

from tools.faults.matrix import ROWS, run_row

NOT_YET: dict[str, str] = {}  # every row is met today (docs/faults.md: which rule catches it)


@pytest.fixture(scope="module")
def nominal():
    return {}


@pytest.mark.slow
@pytest.mark.parametrize(
    "row",
    [pytest.param(r, id=r.name, marks=pytest.mark.xfail(strict=True, reason=NOT_YET[r.name]))
     if r.name in NOT_YET else pytest.param(r, id=r.name) for r in ROWS],
)
def test_fault_row_meets_its_expectation(row, tmp_path_factory, nominal):
    res = run_row(row, tmp_path_factory.getbasetemp() / "faults", nominal)
    assert res.invalid_used == 0, res
    assert res.passed, res


def test_every_kind_has_a_row():
    from tools.faults.fault_spec import KINDS

    kinds = {r.spec.split(":")[0] for r in ROWS}
    assert kinds == set(KINDS), set(KINDS) - kinds
    assert set(NOT_YET) <= {r.name for r in ROWS}


def test_cli_runs_selected_rows_with_json_and_png(tmp_path, capsys):
    import json

    from tools.cli import main

    assert main(["faults", "--only", "corrupt CRC", "--out", str(tmp_path), "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    doc = json.loads(out[-1])
    assert [r["name"] for r in doc["rows"]] == ["corrupt CRC"]
    row = doc["rows"][0]
    assert row["passed"] and row["detected_cycles"] >= 0 and row["invalid_used"] == 0
    assert row["reaction"].startswith("node timeout") and row["state"] == "SAFE"
    assert (tmp_path / "faults.png").stat().st_size > 0
    assert out[0].split()[0] == "fault"


def test_a_scenario_table_can_carry_faults(tmp_path):
    from tools.lockstep_runner import RunRequest, run_scenario
    from tools.logtools.series import load_series

    req = RunRequest(scenario="leg-bezier", duration_s=0.1, out=tmp_path / "x.mcap",
                     overrides=('scenario.faults=["silent:leg0.3@0.05s"]',))
    res = run_scenario(req)
    assert res.metrics["final_mode"] in ("FAULT", "SAFE")
    ev = load_series(res.log_path, ["/faults"]).messages("/faults")
    assert ev[0]["fault"] == "silent:leg0.3@0.05s" and ev[0]["event"] == "start"
