"""`wheelleg sweep report`: plots and page from a results table (written here, no runs)."""

from __future__ import annotations

import pytest

from tools.cli import main
from tools.sweep.sweep_report import write_report
from tools.sweep.table import read_table, write_table

META = {
    "name": "t", "spec": "t.toml", "scenario": "speed-bumps",
    "grid": ["impedance", "mpc.np"], "random": ["mass"],
    "axes": ["impedance", "mpc.np", "mass", "sample", "replicate"],
    "apply": {"impedance": "value", "mpc.np": "value", "mass": "scale"},
    "criteria": ["pitch_p2p_deg < 2.0"], "metrics": ["pitch_p2p_deg", "empty"],
    "figures": ["run.wall_s"],
}


def _rows():
    rows = []
    for i, (imp, np_, mass) in enumerate(
        [(a, n, m) for a in ("adaptive", "constant") for n in (3, 5) for m in (0.9, 1.1)]
    ):
        rows.append({
            "point": i, "point_id": f"id{i}", "status": "ok", "error": None,
            "final_mode": "FAULT" if i == 7 else "ACTIVE", "wall_s": 1.0, "seed": 1,
            "impedance": imp, "mpc.np": np_, "mass": mass, "sample": i % 2, "replicate": 0,
            "pitch_p2p_deg": 1.0 + i * 0.2, "empty": None, "run.wall_s": 0.5,
            "command": f"wheelleg run speed-bumps --seed {i}", "log": None,
        })
    rows.append({
        "point": 8, "point_id": "id8", "status": "failed", "error": "RuntimeError: boom",
        "seed": 1, "impedance": "off", "mpc.np": 3, "mass": 1.0, "sample": 0, "replicate": 0,
        "command": "wheelleg run speed-bumps --seed 8",
    })
    return rows


def test_report_writes_a_png_per_metric_a_heat_map_and_a_page(tmp_path):
    table = tmp_path / "r.parquet"
    write_table(table, _rows(), META, csv=False)
    rows, meta = read_table(table)
    assert len(rows) == 9 and meta == META
    rep = write_report(table, tmp_path / "out")
    names = sorted(p.name for p in rep.pngs)
    assert names == ["pitch_p2p_deg.png", "pitch_p2p_deg_heatmap.png"]  # "empty" has no value
    for p in rep.pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    page = rep.page.read_text()
    assert "![pitch_p2p_deg](pitch_p2p_deg.png)" in page
    assert "![pitch_p2p_deg_heatmap](pitch_p2p_deg_heatmap.png)" in page
    assert "point 8: RuntimeError: boom" in page and "FAULT 1" in page
    # 1.0, 1.2, ..., 2.4 < 2.0 for points 0-4; the failed point counts as not passing
    assert (rep.passed, rep.n) == (5, 9) and f"{5 / 9:.1%}" in page
    assert "`wheelleg run speed-bumps --seed 7`" in page  # worst point of pitch_p2p_deg
    # every finished point that does not pass, with why: points 5, 6 miss, 7 also FAULTed
    why = page.split("## Points that do not pass", 1)[1].split("##", 1)[0]
    assert [ln.split("|")[1].strip() for ln in why.splitlines() if ln.startswith("| ") and
            ln.split("|")[1].strip().isdigit()] == ["5", "6", "7"]
    assert "| 6 | constant | 5 | 0.9 | 0 | pitch_p2p_deg = 2.2 |" in why
    assert "FAULT: -; pitch_p2p_deg = 2.4" in why


def test_report_cli_pass_fraction_sets_the_exit_status(tmp_path, capsys):
    table = tmp_path / "r.parquet"
    write_table(table, _rows(), META, csv=False)
    assert main(["sweep", "report", str(table)]) == 1  # 5/9 against the stored criterion
    assert main(["sweep", "report", str(table), "--min-pass", "0.5"]) == 0
    # < 9 holds everywhere, but the failed point and the one ending in FAULT do not pass: 7/9
    assert main(["sweep", "report", str(table), "--pass", "pitch_p2p_deg < 9"]) == 1
    assert main(["sweep", "report", str(table), "--pass", "pitch_p2p_deg < 9",
                 "--min-pass", "0.77"]) == 0
    assert "7 of 9 points" in capsys.readouterr().out
    capsys.readouterr()
    for bad in (["--pass", "pitch_p2p_deg < x"], ["--metric", "nope"], ["--min-pass", "2"]):
        assert main(["sweep", "report", str(table), *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("content", [b"", b"not parquet"])
def test_report_of_a_file_that_is_no_table_is_one_line(tmp_path, capsys, content):
    bad = tmp_path / "r.parquet"
    bad.write_bytes(content)
    assert main(["sweep", "report", str(bad)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
