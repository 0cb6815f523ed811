"""`wheelleg reproduce --quick`: every paper figure has a row with our value; the figures exist."""

from __future__ import annotations

import json

import pytest

from tools.cli import main
from tools.reproduce import jobs, judge, rows

# Every figure the paper reports (Sec. 4, Sec. 5, Tables 2-3), written out independently of rows().
PAPER_FIGURES = {
    "Table 2 Nc=1", "Table 2 Nc=2", "Table 2 Nc=4", "Fig. 4 Np=3", "Fig. 4 Np=5", "Fig. 4 Np=10",
    "Sec. 4 / Fig. 6",
    "Table 3 MPC 1 Hz", "Table 3 MPC 2 Hz", "Table 3 MPC 4 Hz",
    "Table 3 PI 1 Hz", "Table 3 PI 2 Hz", "Table 3 PI 4 Hz",
    "Fig. 7 MPC", "Fig. 7 PI", "Fig. 10 adaptive", "Fig. 10 constant",
    "Sec. 5.2 adaptive", "Sec. 5.2 constant", "Fig. 12 LF", "Fig. 12 LH", "Fig. 11 adaptive",
}


def test_table_rows_cover_every_paper_figure_and_judge_honestly():
    figures = {r.figure for r in rows()}
    assert figures == PAPER_FIGURES
    keys = {j.key for j in jobs(quick=True)}
    row = next(r for r in rows() if r.figure == "Fig. 7 MPC")
    assert judge(row, 0.29) == "yes" and judge(row, -0.31) == "no" and judge(row, None) == "no data"
    assert {"bumps_adaptive", "bumps_constant", "bezier_pi", "att_mpc_4", "step_nc1"} <= keys


@pytest.mark.slow
def test_reproduce_quick_runs_and_every_row_has_our_value(tmp_path, capsys):
    assert main(["reproduce", "--quick", "-o", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    table = out["table"]
    assert {r["figure"] for r in table} == PAPER_FIGURES
    missing = [f"{r['figure']}: {r['quantity']}" for r in table if r["ours"] is None]
    assert not missing, missing
    names = {p.split("/")[-1] for p in out["figures"]}
    for fig in ("fig4", "fig5", "fig6", "fig7", "fig8", "fig10", "fig11", "fig12"):
        assert any(n.startswith(fig) for n in names), fig
