"""Reports: the reference figures, the energy flow, the summary and the changed parameters,
from a log file of any format or from the run store, as HTML or PDF."""

import json
import re

import pytest

from shev_dash.cli import main
from shev_dash.io.report import ReportError, fig_sankey, from_log, html_report, write_report

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """ARTERIAL (fuzzy, at 10 ms) logged in every format, and a heavier car's run."""
    folder = tmp_path_factory.mktemp("logs")
    for fmt in ("parquet", "csv", "mf4"):
        assert main(["run", "--dt", "0.01", "--log", str(folder / f"fuzzy.{fmt}"), "--json"]) == 0
    assert main(["run", "--dt", "0.01", "--strategy", "thermostat", "--set", "vehicle.mass_kg=1500",
                 "--log", str(folder / "heavy.parquet"), "--json"]) == 0
    return folder


def test_html_report_has_the_reference_figures_summary_and_changes(logs, capsys):
    capsys.readouterr()
    out = logs / "fuzzy.html"
    assert main(["report", str(logs / "fuzzy.parquet"), "--out", str(out)]) == 0
    page = out.read_text()
    assert page.count("<svg") == 6  # speed, SOC, powers, engine map, modes, energy flow
    for title in ("Vehicle speed and the cycle", "Battery state of charge", "APU power and battery power",
                  "Engine operating points", "Working mode", "Energy flow"):
        assert title in page, title
    summary = json.loads((logs / "fuzzy.parquet.json").read_text())["summary"]
    assert f"{summary['fuel_corrected_l_per_100km']:.2f}" in page and f"{summary['soc_final']:.4f}" in page
    assert "the default vehicle, unchanged" in page
    assert not re.search(r'(src|href)="https?:|url\(https?:', page)  # nothing loaded from outside


CLOCKED = ("wall_time_s", "realtime_factor", "kernel_time_s", "kernel_realtime_factor")  # wall-clock figures


def test_every_log_format_gives_the_same_report_data(logs):
    parquet, csv, mf4 = (from_log(logs / f"fuzzy.{fmt}") for fmt in ("parquet", "csv", "mf4"))
    for other in (csv, mf4):
        clockless = lambda s: {k: v for k, v in s.items() if k not in CLOCKED}  # noqa: E731
        assert clockless(other.summary) == clockless(parquet.summary)  # three runs of the same model
        for name in ("vehicle_speed_kmh", "soc", "apu_power_w", "mode"):
            assert len(other.columns[name]) == len(parquet.columns[name])
            assert abs(other.columns[name] - parquet.columns[name]).max() <= 1e-6 * max(1.0, abs(parquet.columns[name]).max())


def test_comparison_pdf_and_changed_parameters(logs):
    runs = [from_log(logs / "fuzzy.parquet"), from_log(logs / "heavy.parquet")]
    page = html_report(runs)
    assert "fuzzy.parquet" in page and "heavy.parquet" in page and "comparison of 2 runs" in page
    assert re.search(r"<td>vehicle\.mass_kg</td><td>1373\.0</td><td>1500\.0</td>", page)
    assert re.search(r"<td>controller\.strategy</td><td>fuzzy</td><td>thermostat</td>", page)
    pdf = write_report(runs, logs / "compare.pdf")
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and data.count(b"/Type /Page\n") + data.count(b"/Type /Page ") >= 5


def test_the_energy_flow_balances_what_the_ledger_says(logs):
    run = from_log(logs / "fuzzy.parquet")
    fig = fig_sankey(run)
    energy = run.summary["energy_kwh"]
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert any(f"{energy['fuel']:.3f}" in t for t in texts)  # fuel in, as the ledger books it
    assert any("battery charged" in t for t in texts) == (energy["battery_out"] < 0)


def test_bad_sources_are_named(tmp_path, logs, capsys):
    (tmp_path / "notes.txt").write_text("hello")
    assert main(["report", str(tmp_path / "notes.txt")]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "missing.parquet")]) == 2
    assert "no such log file" in capsys.readouterr().err
    (tmp_path / "short.csv").write_text("time_s [s],soc [-]\n0.0,0.7\n")
    with pytest.raises(ReportError, match="short.csv: the log has no vehicle_speed_kmh"):
        html_report([from_log(tmp_path / "short.csv")])
    with pytest.raises(ReportError, match="a report is .html or .pdf"):
        write_report([from_log(logs / "fuzzy.parquet")], tmp_path / "report.docx")
