"""`wheelleg sweep` end to end on a 2-worker LocalCluster: a handful of short leg-step points."""

from __future__ import annotations

import os

import pytest

from tools.cli import main
from tools.errors import UsageError
from tools.lockstep_runner import run_scenario
from tools.sweep.execute import SweepOptions, run_sweep
from tools.sweep.table import read_table, write_table

SPEC = """
scenario = "leg-step"
seed = 11
duration_s = 0.3
samples = 1
pass = ["overshoot_pct < 5.0"]
[grid]
"mpc.nc" = [1, 2]
[random]
"plant.plate.mass_kg" = { dist = "uniform", low = 0.9, high = 1.1, apply = "scale" }
"""


def _spec(tmp_path, text=SPEC):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def raise_on_nc2(req):
    """A run that raises on the points with mpc.nc=2 (the others run normally)."""
    if "mpc.nc=2" in req.overrides:
        raise RuntimeError("injected failure")
    return run_scenario(req)


def die_on_nc2(req):
    """The worker process dies on the points with mpc.nc=2."""
    if "mpc.nc=2" in req.overrides:
        os._exit(3)
    return run_scenario(req)


@pytest.mark.slow
def test_table_equals_single_runs_bit_for_bit_and_resume_skips_done_points(tmp_path):
    out = tmp_path / "r.parquet"
    res = run_sweep(_spec(tmp_path), SweepOptions(out=out, workers=2, csv=True))
    assert [r["status"] for r in res.rows] == ["ok", "ok"]
    assert out.with_suffix(".csv").stat().st_size > 0
    rows, meta = read_table(out)
    assert meta["grid"] == ["mpc.nc"] and meta["random"] == ["plant.plate.mass_kg"]
    assert "overshoot_pct" in meta["metrics"] and "run.wall_s" in meta["figures"]
    assert not set(meta["metrics"]) & set(meta["figures"])
    for row, point in zip(rows, res.points, strict=True):
        alone = run_scenario(point.request(tmp_path / f"alone{point.index}.mcap"))
        det = {k: v for k, v in alone.metrics.items() if k in meta["metrics"]}
        assert len(det) == len(meta["metrics"]) > 3
        assert {k: row[k] for k in det} == det  # bit-identical, the None/NaN-free ones and all
        assert row["final_mode"] == alone.metrics["final_mode"]
        assert row["mpc.nc"] == int(point.run.overrides[0].split("=")[1])
    assert rows[0]["seed"] == rows[1]["seed"]  # common random numbers across the grid

    # drop one finished row: --resume runs that one only and keeps the other row as it was
    write_table(out, rows[:1], meta, csv=False)
    again = run_sweep(_spec(tmp_path), SweepOptions(out=out, workers=2, resume=True))
    assert again.ran == 1
    assert again.rows[0]["wall_s"] == rows[0]["wall_s"]  # not re-run: the stored row
    assert again.rows[1]["overshoot_pct"] == rows[1]["overshoot_pct"]
    assert again.rows[1]["wall_s"] != rows[1]["wall_s"]
    done = run_sweep(_spec(tmp_path), SweepOptions(out=out, workers=2, resume=True))
    assert done.ran == 0 and len(done.rows) == 2


@pytest.mark.slow
def test_a_point_that_raises_is_recorded_failed_and_the_sweep_finishes(tmp_path):
    out = tmp_path / "r.parquet"
    res = run_sweep(_spec(tmp_path), SweepOptions(out=out, workers=2), runner=raise_on_nc2)
    by_nc = {r["mpc.nc"]: r for r in res.rows}
    assert by_nc[1]["status"] == "ok" and by_nc[1]["overshoot_pct"] is not None
    assert by_nc[2]["status"] == "failed"
    assert by_nc[2]["error"].startswith("RuntimeError: injected failure (test_sweep.py:")
    assert by_nc[2]["command"].startswith("wheelleg run leg-step")
    rows, _ = read_table(out)
    assert [r["status"] for r in rows] == ["ok", "failed"]
    # a resume runs the failed point again (and it fails again: the same error line)
    again = run_sweep(_spec(tmp_path), SweepOptions(out=out, workers=2, resume=True),
                      runner=raise_on_nc2)
    assert again.ran == 1 and again.rows[1]["error"] == by_nc[2]["error"]


@pytest.mark.slow
def test_a_worker_that_dies_is_a_failed_point_after_dasks_retries(tmp_path):
    res = run_sweep(_spec(tmp_path), SweepOptions(out=tmp_path / "r.parquet", workers=2),
                    runner=die_on_nc2)
    by_nc = {r["mpc.nc"]: r for r in res.rows}
    assert by_nc[1]["status"] == "ok"
    assert by_nc[2]["status"] == "failed" and "KilledWorker" in by_nc[2]["error"]


@pytest.mark.slow
def test_cli_sweep_on_an_existing_cluster_keeps_logs_and_report_exit_follows_pass(
    tmp_path, capsys
):
    from distributed import LocalCluster

    out, logs = tmp_path / "r.parquet", tmp_path / "logs"
    spec = _spec(tmp_path, SPEC.replace('"mpc.nc" = [1, 2]', '"mpc.nc" = [2]'))
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=":0") as cluster:
        code = main(
            ["sweep", str(spec), "--out", str(out), "--scheduler", cluster.scheduler_address,
             "--keep-logs", str(logs)]
        )
    text = capsys.readouterr().out
    assert code == 0, text
    assert "1 finished, 0 failed" in text and "point 0: wheelleg run leg-step" in text
    assert "pass (overshoot_pct < 5): 100.0% of 1 points" in text
    (row,), _ = read_table(out)
    assert os.path.getsize(row["log"]) > 0 and row["log"].startswith(str(logs))
    assert main(["sweep", "report", str(out), "-o", str(tmp_path / "rep")]) == 0
    assert main(["sweep", "report", str(out), "--pass", "overshoot_pct < -1"]) == 1
    assert "0 of 1 points" in capsys.readouterr().out
    assert main(["sweep", str(spec), "--out", str(out)]) == 2  # exists, no --resume



@pytest.mark.slow
def test_seed_option_draws_the_same_plan_afresh_and_is_recorded(tmp_path):
    spec = _spec(tmp_path)
    axis = "plant.plate.mass_kg"

    def sweep(name, seed=None):
        res = run_sweep(spec, SweepOptions(out=tmp_path / name, workers=1, seed=seed))
        assert all(r["status"] == "ok" for r in res.rows), res.rows[0]["error"]
        return [(r["mpc.nc"], r[axis], r["seed"]) for r in res.rows]

    base, again, fresh = sweep("a.parquet"), sweep("b.parquet", 11), sweep("c.parquet", 12)
    assert again == base  # the file's own seed
    assert [nc for nc, _, _ in fresh] == [nc for nc, _, _ in base]  # the same plan
    assert all(f[1] != b[1] and f[2] != b[2] for f, b in zip(fresh, base, strict=True))
    assert read_table(tmp_path / "c.parquet")[1]["seed"] == 12
    assert read_table(tmp_path / "a.parquet")[1]["seed"] == 11

def test_a_negative_seed_option_is_refused_before_any_run(tmp_path):
    with pytest.raises(UsageError, match="--seed -1"):
        run_sweep(_spec(tmp_path), SweepOptions(out=tmp_path / "a.parquet", seed=-1))
    assert not (tmp_path / "a.parquet").exists()
