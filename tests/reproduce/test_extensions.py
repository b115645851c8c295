"""Issue 12's reproduce experiments: rate vs energy budget, rate vs altitude range."""

from __future__ import annotations

import csv

from service.cli import main
from service.reproduce.claims import Row, altitude_verdict
from service.reproduce.experiments import EXPERIMENTS, Settings
from service.reproduce.tasks import execute


def test_quick_energy_writes_png_csv_and_a_report_paragraph(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["reproduce", "--quick", "--only", "energy", "--out", str(out), "--workers", "1"]
    code = main([*argv, "--no-progress"])
    assert code == 0, capsys.readouterr().err
    assert (out / "energy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "energy.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert {r["variant"] for r in rows} == {"global", "asm"}
    assert all(r["status"] == "ok" and r["verified"] == "True" for r in rows)
    for r in rows:
        assert float(r["propulsion_energy_j"]) <= float(r["budget_J"]) * (1 + 1e-6)
    by_budget = sorted(
        (float(r["budget_J"]), float(r["total_rate_bps_hz"]))
        for r in rows
        if r["variant"] == "global"
    )
    assert by_budget[0][1] < by_budget[-1][1]  # the least energy costs rate
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "### `energy`" in report and "![energy](energy.png)" in report
    assert "at the least energy" in report


def test_altitude_experiment_rows_verdict_and_figure(tmp_path):
    runs = [
        r
        for r in EXPERIMENTS["altitude"].build(Settings(seeds=(0,), quick=True))
        if r.params["H_max_m"] in (20.0, 60.0) and r.params["environment"] in (0.0, 1.0)
    ]
    rows = [Row(run, execute(run.task)) for run in runs]
    assert all(r.outcome.ok and r.outcome.verified for r in rows)
    free = [r for r in rows if r.run.params["environment"] == 0.0]
    assert all(set(r.outcome.altitudes_m) == {20.0} for r in free)  # free space flies lowest
    urban = {r.run.params["H_max_m"]: r for r in rows if r.run.params["environment"] == 1.0}
    assert urban[60.0].outcome.total_rate_bps_hz >= urban[20.0].outcome.total_rate_bps_hz
    assert max(urban[60.0].outcome.altitudes_m) > 20.0  # urban LoS climbs
    verdict = altitude_verdict(rows)
    assert "free_space" in verdict.measured and "urban" in verdict.measured

    from service.reproduce.plots import draw

    path = draw("altitude", rows, tmp_path)
    assert path is not None and path.read_bytes()[:4] == b"\x89PNG"
