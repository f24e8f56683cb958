"""``tgld bench`` with no name: every benchmark into one markdown report, on tiny sizes."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from server.benches import Figure, at_least, at_most
from server.benches.report import SECTIONS, ReportSizes, render, run_report
from server.cli import main


def test_a_figure_is_judged_against_its_target() -> None:
    assert at_most("p99", 1.5, "ms", 2.0).met is True
    assert at_most("p99", 2.5, "ms", 2.0).met is False
    assert at_least("ratio", 12.0, "x", 10.0).met is True
    assert at_least("ratio", math.nan, "x", 10.0).met is None, "nothing measured is not a pass"
    assert Figure("n", 1234.4, "MB").value_text() == "1,234"
    assert Figure("n", 0.01234, "ms").value_text() == "0.012"
    assert Figure("n", math.nan, "ms").value_text() == "n/a"


def test_the_report_runs_the_quick_sections_with_typed_figures(tmp_path: Path) -> None:
    lines: list[str] = []
    report = run_report(ReportSizes.tiny(), ("sim", "export"), progress=lines.append)
    assert [s.name for s in report.sections] == ["sim", "export"]
    assert not report.failed, [s.error for s in report.sections]
    by = {s.name: s for s in report.sections}
    names = [f.name for f in by["sim"].figures]
    assert "ratio episode / highway-env" in names
    ratio = next(f for f in by["sim"].figures if f.name == "ratio episode / highway-env")
    assert ratio.target == ">= 10 x" and ratio.met is not None and ratio.value > 0
    export_targets = {f.target for f in by["export"].figures}
    assert export_targets == {"<= 10 s", "<= 200 MB"}
    assert all(s.load_before >= 0.0 and s.wall_s > 0.0 for s in report.sections)
    md = render(report)
    assert md.startswith("# tgld bench report")
    assert "2 cores" in md or f"{report.cpu_count} cores" in md
    assert "## sim" in md and "## export" in md and "## controller" not in md
    assert "| ratio episode / highway-env |" in md
    assert len(lines) == 4, lines  # one line as each section starts, one as it ends


def test_a_failing_section_is_reported_and_the_others_still_run(monkeypatch) -> None:
    from server.benches import report as rep

    def boom(_sizes):
        raise RuntimeError("the bench broke")

    monkeypatch.setitem(rep.RUNNERS, "controller", boom)
    report = run_report(ReportSizes(sim_seconds=0.05), ("controller", "sim"))
    assert report.failed
    assert report.sections[0].name == "controller" and report.sections[0].figures == ()
    assert report.sections[1].figures, "sim still measured"
    assert report.sections[0].error.startswith("RuntimeError: the bench broke (at test_bench_report.py:")
    assert "**FAILED**: `RuntimeError: the bench broke (at test_bench_report.py:" in render(report)


def test_unknown_sections_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown section"):
        run_report(ReportSizes.tiny(), ("sim", "nonsense"))


def test_tgld_bench_without_a_name_writes_the_report(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench" / "report.md"
    assert main(["bench", "--tiny", "--only", "sim", "--out", str(out)]) == 0
    md = out.read_text()
    assert "## sim" in md and "## trust" not in md
    printed = capsys.readouterr()
    assert f"report written to {out}" in printed.out


def test_every_bench_is_still_a_subcommand_and_the_runner_is_not() -> None:
    from server.cli import build_parser

    parser = build_parser()
    for name in ("sim", "controller", "trust", "server", "export"):
        assert parser.parse_args(["bench", name]).bench == name
    assert parser.parse_args(["bench"]).bench is None
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "report"])


@pytest.mark.slow
def test_the_whole_report_on_tiny_sizes_has_every_section_and_no_request_logs(tmp_path: Path, capsys) -> None:
    out = tmp_path / "report.md"
    rc = main(["bench", "--tiny", "--out", str(out)])
    printed = capsys.readouterr()
    md = out.read_text()
    assert rc == 0, md
    for name in SECTIONS:
        assert f"## {name}" in md
    assert "**FAILED**" not in md
    assert "key-to-state p99 (thread, N=1)" in md and "inputs lost (thread, N=1)" in md
    assert "trust update p99" in md and "Spearman rho" in md
    assert "| tgld decision p99, live (in episode, GC on) |" in md and "<= 2 ms" in md
    assert "HTTP Request" not in printed.out + printed.err, "no per-request log lines"
    assert "Warning" not in printed.err, "warnings go into the report, not the console"
    assert len(printed.out.splitlines()) == 2 * len(SECTIONS) + 1


def test_a_partly_failed_section_keeps_what_it_measured(monkeypatch) -> None:
    from server.benches import report as rep

    def half(_sizes):
        raise rep.PartlyFailed((Figure("lateness p99 (thread, N=1)", 1.0, "ms"),), "the table", "process, N=8: boom")

    monkeypatch.setitem(rep.RUNNERS, "server", half)
    report = run_report(ReportSizes(), ("server",))
    (section,) = report.sections
    assert report.failed and section.error == "process, N=8: boom"
    assert [f.name for f in section.figures] == ["lateness p99 (thread, N=1)"]
    md = render(report)
    assert "**FAILED**: `process, N=8: boom`" in md and "| lateness p99 (thread, N=1) |" in md and "the table" in md
