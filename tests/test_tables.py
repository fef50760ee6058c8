"""The results tables (mnn_torch.paper.tables) and the bench's tables
(mnn_cli.bench.tables): they hold the reports' and bench runs' numbers, the
spread is the min / max of the inputs, the README block replacement is
idempotent and touches nothing else, a bad report or bench output is one line
and exit code 2."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from mnn_cli.bench import tables as bench_tables
from mnn_torch.paper import tables

ROOT = Path(__file__).resolve().parents[1]
AMD_REPORT = ROOT / "docs" / "reports" / "reproduce-seed0-amd.json"


def _report():
    return json.loads(AMD_REPORT.read_text())


def _scaled(report: dict, factor: float, seed: int) -> dict:
    """The report with every Table 1, Fig. 5, E3 max-dev and ablation figure times ``factor``."""
    r = copy.deepcopy(report)
    r["seed"] = seed
    p = r["ours"]["paper"]
    for k in ("sse", "sset", "sset_outside"):
        p[k] *= factor
    line = p["tracking"]["line"]["neural"]
    line["max_error_m"] *= factor
    line["max_abs_z"] *= factor
    for preset in ("singular", "singular_mujoco"):
        for case, res in r["ours"][preset]["tracking"].items():
            for ctl, m in res.items():
                if ctl != "path" and isinstance(m, dict) and "max_dev_m" in m:
                    m["max_dev_m"] *= factor
    for a in r["ablation"]:
        a["sse"] *= factor
        a["sset"] *= factor
    return r


def _rows(markdown: str) -> list:
    """The cells of every table row of ``markdown`` (header and separator rows dropped)."""
    out = []
    for line in markdown.splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            out.append([c.strip() for c in line.strip().strip("|").split("|")])
    return out


def _row(markdown: str, first: str, *more: str) -> list:
    hits = [r for r in _rows(markdown) if r[0] == first and r[1:1 + len(more)] == list(more)]
    assert len(hits) == 1, (first, more, hits)
    return hits[0]


def _spread(cell: str) -> tuple:
    lo, rest = cell.split(" - ", 1)
    hi, count = rest.split(" (")
    return float(lo), float(hi), int(count.rstrip(")"))


def _close(cell: str, value: float) -> bool:
    return float(cell) == pytest.approx(value, rel=5e-3)


def test_table1_and_fig5_hold_the_reports_figures():
    rep = _report()
    runs = [tables.run_from_report(rep, "amd")]
    t1, f5 = tables.table1(runs), tables.fig5(runs)
    p = rep["ours"]["paper"]
    sse = _row(t1, "SSE (training, 1000 points)")
    assert sse[1] == "0.05" and _close(sse[2], p["sse"])
    inside = _row(t1, "SSET (test, 500 points inside the training region)")
    assert inside[1] == "0.08" and _close(inside[2], p["sset"])
    assert _close(_row(t1, "SSET (test, 500 points just outside it)")[2], p["sset_outside"])
    assert _close(_row(f5, "max Cartesian error (m)")[2], p["tracking"]["line"]["neural"]["max_error_m"])
    assert _close(_row(f5, "max abs z = N^T dphi/dq")[2], p["tracking"]["line"]["neural"]["max_abs_z"])
    assert len(_rows(t1)[0]) == 3  # one report: no spread column


def test_e3_rows_hold_max_dev_and_unstable_per_case_controller_and_plant():
    rep = _report()
    md = tables.e3([tables.run_from_report(rep, "amd")])
    for preset, plant in tables.PLANTS:
        for case, res in rep["ours"][preset]["tracking"].items():
            for ctl, m in res.items():
                if ctl == "path" or not isinstance(m, dict) or "max_dev_m" not in m:
                    continue
                row = _row(md, case, tables.CONTROLLER_NAMES[ctl], plant)
                assert row[4] == ("yes" if m["unstable"] else "no")
                assert _close(row[3].strip("()"), m["max_dev_m"])
                assert row[3].startswith("(") == bool(m["unstable"])


def test_ablation_rows_hold_every_reading():
    rep = _report()
    md = tables.ablation([tables.run_from_report(rep, "amd")])
    rows = _rows(md)[1:]
    assert len(rows) == len(rep["ablation"])
    for row, a in zip(rows, rep["ablation"]):
        assert row[0] == a["label"]["q0_mode"] and row[1] == a["label"]["model"]
        assert _close(row[5], a["sse"]) and _close(row[6], a["sset"])


def test_spread_is_min_and_max_of_the_inputs_with_their_count():
    rep = _report()
    reps = [rep, _scaled(rep, 1.5, 1), _scaled(rep, 0.5, 2)]
    runs = [tables.run_from_report(r, f"r{i}") for i, r in enumerate(reps)]
    t1 = tables.table1(runs)
    row = _row(t1, "SSE (training, 1000 points)")
    assert _close(row[2], rep["ours"]["paper"]["sse"])  # the first report's value
    lo, hi, n = _spread(row[3])
    sses = [r["ours"]["paper"]["sse"] for r in reps]
    assert (lo, hi, n) == (pytest.approx(min(sses), rel=5e-3), pytest.approx(max(sses), rel=5e-3), 3)
    abl = tables.ablation(runs)
    first = _rows(abl)[1]
    vals = [r["ablation"][0]["sset"] for r in reps]
    lo, hi, n = _spread(first[8])
    assert (lo, hi, n) == (pytest.approx(min(vals), rel=5e-3), pytest.approx(max(vals), rel=5e-3), 3)
    e3 = tables.e3(runs)
    dev = [r["ours"]["singular"]["tracking"]["X1"]["neural"]["max_dev_m"] for r in reps]
    lo, hi, n = _spread(_row(e3, "X1", "neural", "ideal")[5])
    assert (lo, hi, n) == (pytest.approx(min(dev), rel=5e-3), pytest.approx(max(dev), rel=5e-3), 3)
    assert tables.spread([3.0, 1.0, 2.0, None, float("nan")]) == (1.0, 3.0, 3)


def test_unstable_runs_are_left_out_of_the_deviation_spread():
    rep = _report()
    other = copy.deepcopy(rep)
    other["ours"]["singular"]["tracking"]["X1"]["neural"].update(unstable=True, max_dev_m=5.0)
    runs = [tables.run_from_report(rep, "a"), tables.run_from_report(other, "b")]
    row = _row(tables.e3(runs), "X1", "neural", "ideal")
    lo, hi, n = _spread(row[5])
    assert n == 1 and hi < 1.0
    assert row[6] == "1 of 2"


def test_runs_are_named_by_seed_and_machine():
    rep = _report()
    s1 = copy.deepcopy(rep)
    s1["seed"] = 1
    s1["machine"]["name"] = "test box"
    text = tables.results_section([tables.run_from_report(rep, "a.json"), tables.run_from_report(s1, "b.json")])
    assert "run 1: `a.json`: seed 0, AMD EPYC, 2 CPUs, " + rep["machine"]["platform"] in text
    assert "run 2: `b.json`: seed 1, test box" in text


def test_readme_block_replacement_is_idempotent_and_leaves_the_rest_byte_identical(tmp_path):
    before = "# title\r\n\nsome text \u00e9\n\n"
    after = "\n## Next\n\ntrailing   \n"
    readme = tmp_path / "README.md"
    readme.write_bytes((before + tables.BEGIN + "\nold table\n" + tables.END + after).encode())
    results = tmp_path / "docs" / "results.md"
    results.parent.mkdir()
    args = ["--report", str(AMD_REPORT), "--readme", str(readme), "--results", str(results)]
    assert tables.main(args) == 0
    once_readme, once_results = readme.read_bytes(), results.read_bytes()
    assert once_readme.startswith((before + tables.BEGIN).encode())
    assert once_readme.endswith((tables.END + after).encode())
    assert b"old table" not in once_readme and b"| Table 1: SSE (training) | 0.05 |" in once_readme
    assert tables.main(args) == 0
    assert readme.read_bytes() == once_readme and results.read_bytes() == once_results


def test_results_page_keeps_its_hand_written_text(tmp_path):
    results = tmp_path / "results.md"
    results.write_text("# Results\n\nintro\n\n" + tables.BEGIN + "\n" + tables.END + "\n\n## Panda\n\ntext\n")
    assert tables.main(["--report", str(AMD_REPORT), "--results", str(results)]) == 0
    text = results.read_text()
    assert text.startswith("# Results\n\nintro\n\n" + tables.BEGIN + "\n")
    assert text.endswith(tables.END + "\n\n## Panda\n\ntext\n")
    assert "### Table 1 (E1)" in text and "### Ablation" in text


def _cli(*args, cwd=ROOT, module="mnn_torch.paper.tables"):
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


@pytest.mark.parametrize("content", [None, "{not json", "[1, 2]", '{"ours": {}}', '{"ours": {"paper": {"sse": "x"}}}',
                                     '{"ours": {"paper": {"sse": 1, "sset": 1}}, "ablation": [{"name": "a"}]}'])
def test_missing_or_malformed_report_is_one_line_and_exit_2(tmp_path, content):
    bad = tmp_path / "report.json"
    if content is not None:
        bad.write_text(content)
    readme = tmp_path / "README.md"
    readme.write_text(tables.BEGIN + "\n" + tables.END + "\n")
    r = _cli("--report", str(AMD_REPORT), "--report", str(bad), "--readme", str(readme))
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and str(bad) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert readme.read_text() == tables.BEGIN + "\n" + tables.END + "\n"


def test_readme_without_the_markers_is_one_line_and_exit_2(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    r = _cli("--report", str(AMD_REPORT), "--readme", str(readme))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "results:begin" in r.stderr
    assert readme.read_text() == "# no markers\n"


def test_flat_figures_of_a_run_add_to_the_spread():
    rep = _report()
    flat = {"figures": {"ours.paper.sse": 1.0, "ours.paper.sset": 2.0}, "seed": 3, "machine": {"cpus": 4}}
    runs = [tables.run_from_report(rep, "a"), tables.run_from_report(flat, "b")]
    lo, hi, n = _spread(_row(tables.table1(runs), "SSE (training, 1000 points)")[3])
    assert n == 2 and hi == 1.0
    _, _, n = _spread(_row(tables.table1(runs), "SSET (test, 500 points just outside it)")[3])
    assert n == 1


WORKSPACE_BENCH = sorted((ROOT / "docs" / "bench").glob("workspace-*.json"))
TRACK_EVAL = sorted((ROOT / "docs" / "bench").glob("track-*.json"))
CRITERIA_BENCH = sorted((ROOT / "docs" / "bench").glob("criteria-*.json"))
PAPER_SEEDED_EVAL = sorted((ROOT / "docs" / "bench").glob("paper-seeded-*.json"))


@pytest.mark.skipif(not WORKSPACE_BENCH, reason="no committed workspace bench run")
def test_the_workspace_tables_hold_the_bench_runs_figures_and_the_readme_holds_them():
    import json

    path = WORKSPACE_BENCH[0]
    ws = json.loads(path.read_text())["workspace"]
    md = bench_tables.workspace_table(ws)
    home = ws["seed_sets"]["home"]["ours"]
    assert f"| home | network + Newton (batched) | {100 * home['solved']:.2f}% |" in md
    assert f"{home['solves_per_s']:.0f}" in md
    short = bench_tables.workspace_headline(ws)
    assert f"| home | {100 * home['solved']:.2f}%, {home['solves_per_s']:.0f} |" in short
    assert f"p99 {ws['stream']['refined']['p99_us']:.0f} us" in short
    # README.md holds the short form and docs/workspace.md the full tables `make docs` writes from the committed run
    for page, body in ((ROOT / "README.md", short), (ROOT / "docs" / "workspace.md", md)):
        text = page.read_text()
        rel = path.relative_to(ROOT).as_posix()
        body = f"<!-- generated by `make docs` from {rel}; do not edit by hand -->\n\n" + body
        assert tables.replace_block(text, body, str(page), bench_tables.WS_BEGIN, bench_tables.WS_END) == text, page


def _pages_hold(path, md, pages, begin, end):
    """Each page (relative to the checkout) holds md between its markers as `make docs` writes it from path."""
    rel = path.relative_to(ROOT).as_posix()
    body = f"<!-- generated by `make docs` from {rel}; do not edit by hand -->\n\n" + md
    for page in pages:
        text = (ROOT / page).read_text()
        assert tables.replace_block(text, body, page, begin, end) == text, page


@pytest.mark.skipif(not TRACK_EVAL, reason="no committed tracking run")
def test_the_tracking_table_holds_the_eval_runs_figures_and_its_page_holds_it():
    import json

    path = TRACK_EVAL[0]
    track = json.loads(path.read_text())["tracking"]["track"]
    md = tables.track_table(track)
    rows = [line for line in md.splitlines() if line.startswith("| ideal") or line.startswith("| mujoco")]
    want = sum(len([k for k in tables.TRACK_NAMES if k in track[p]]) for p in ("ideal", "mujoco") if p in track)
    assert len(rows) == want > 0
    m = track["ideal"]["neural"]
    assert f"| ideal | {tables.TRACK_NAMES['neural']} | {1e3 * m['max_dev_m']:.3g} | {1e3 * m['rms_dev_m']:.3g} |" in md
    _pages_hold(path, md, ("docs/control.md",), tables.TRACK_BEGIN, tables.TRACK_END)


@pytest.mark.parametrize("main, flag, content, begin, end, message", [
    (lambda *a: tables.main(["--report", str(AMD_REPORT), *a]), "--track", '{"tracking": {"circle": {}}}',
     tables.TRACK_BEGIN, tables.TRACK_END, "not an eval report with a tracking.track section"),
    (lambda *a: bench_tables.main(list(a)), "--criteria", '{"criteria": {"targets": 3}}',
     bench_tables.CR_BEGIN, bench_tables.CR_END, "not a bench output with a criteria section"),
])
def test_a_table_file_of_the_wrong_kind_is_one_error(tmp_path, capsys, main, flag, content, begin, end, message):
    bad = tmp_path / "b.json"
    bad.write_text(content)
    doc = tmp_path / "doc.md"
    doc.write_text(begin + "\n" + end + "\n")
    assert main(flag, str(bad), flag + "-doc", str(doc)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert doc.read_text() == begin + "\n" + end + "\n"


@pytest.mark.skipif(not PAPER_SEEDED_EVAL, reason="no committed paper-seeded eval run")
def test_the_paper_seeded_table_holds_the_eval_and_run_1_and_its_page_holds_it():
    import json

    path = PAPER_SEEDED_EVAL[0]
    ev = json.loads(path.read_text())
    import dataclasses

    # run 1 as `make docs` reads it: the first report, named by its path from the checkout
    run = dataclasses.replace(tables.load_run(AMD_REPORT), source=AMD_REPORT.relative_to(ROOT).as_posix())
    md = tables.paper_seeded_table(ev, run)
    assert f"| previous | yes | {ev['sse']:.3g} | {ev['sset']:.3g} | {ev['sset_outside']:.3g} |" in md
    assert f"| fixed | no | {run.figures['ours.paper.sse']:.3g} |" in md
    previous = [n for n, lb in run.ablation_labels.items() if lb["q0_mode"] == "previous"]
    assert md.count("| previous | no |") == len(previous) > 0
    for page in (ROOT / "docs" / "readings.md",):
        text = page.read_text()
        rel = path.relative_to(ROOT).as_posix()
        body = (f"<!-- generated by `make docs` from {rel} and {run.source}; do not edit by hand -->\n\n" + md)
        assert tables.replace_block(text, body, str(page), tables.PS_BEGIN, tables.PS_END) == text, page


@pytest.mark.skipif(not CRITERIA_BENCH, reason="no committed criteria bench")
def test_the_criteria_table_holds_the_bench_runs_figures_and_its_page_holds_it():
    import json

    path = CRITERIA_BENCH[0]
    cr = json.loads(path.read_text())["criteria"]
    md = bench_tables.criteria_table(cr)
    for name, (key, label, peers) in bench_tables.CR_KEYS.items():
        rows = [line for line in md.splitlines() if line.startswith(f"| {name} |")]
        solvers = [s for s in bench_tables.CR_SOLVERS if s in cr[name]]
        assert len(rows) == len(solvers) + len([p for p in peers if "solver" in cr[name].get(p, {})]) > 0
        ex = cr[name]["exact"]
        assert f"| {ex['solved'] * 100:.1f}% | {ex['solves_per_s']:,.0f} | {label} {ex[key]:.3g} |" in md
        for p in peers:
            vs = cr[name].get(p, {}).get("vs_exact")
            if vs:
                assert f"{vs['ours_at_least_theirs'] * 100:.1f}% of {vs['both_solved']}" in md
    _pages_hold(path, md, ("docs/criteria.md",), bench_tables.CR_BEGIN, bench_tables.CR_END)
    # a network's heads are named beside its figures alone (one head: nothing said)
    for name in bench_tables.CR_KEYS:
        net = cr[name].get("network")
        if net:
            for k, h, r, said in ((5, None, None, "(5 heads; network alone"), (1, None, None, "(network alone"),
                                  (5, None, 0.002, "(5 heads, robust loss 0.002; network alone"),
                                  (1, None, 0.002, "(robust loss 0.002; network alone"),
                                  (8, [256, 256, 256], 0.002, "(8 heads, 3 x 256 hidden, robust loss 0.002; network alone"),
                                  (1, [64, 32], None, "(hidden 64, 32; network alone")):
                one = bench_tables.criteria_table({**cr, name: {**cr[name], "network": {**net, "heads": k, "hidden": h, "loss_robust": r}}})
                assert said in one


def test_a_workspace_file_that_is_not_a_bench_result_is_one_error(tmp_path, capsys):
    bad = tmp_path / "b.json"
    bad.write_text('{"workspace": {"seed_sets": 3}}')
    readme = tmp_path / "README.md"
    readme.write_text(bench_tables.WS_BEGIN + "\n" + bench_tables.WS_END + "\n")
    assert bench_tables.main(["--workspace", str(bad), "--readme", str(readme)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a bench result with a workspace section" in err[0]


@pytest.mark.parametrize("flag, content", [("--workspace", None), ("--paths", "{not json"), ("--collision", '{"collision": []}')])
def test_the_bench_tables_command_says_a_bad_file_in_one_line_and_exits_2(tmp_path, flag, content):
    bad = tmp_path / "bench.json"
    if content is not None:
        bad.write_text(content)
    doc = tmp_path / "doc.md"
    begin, end = {"--workspace": (bench_tables.WS_BEGIN, bench_tables.WS_END), "--paths": (bench_tables.PATHS_BEGIN, bench_tables.PATHS_END),
                  "--collision": (bench_tables.COLLISION_BEGIN, bench_tables.COLLISION_END)}[flag]
    doc.write_text(begin + "\n" + end + "\n")
    r = _cli(flag, str(bad), flag + "-doc", str(doc), module="mnn_cli.bench.tables")
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and str(bad) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert doc.read_text() == begin + "\n" + end + "\n"


def test_the_bench_tables_command_rewrites_only_its_blocks_and_twice_changes_nothing(tmp_path):
    """The paths table from the committed run into a page between hand-written text: the text outside
    the markers stays byte for byte and a second run changes nothing."""
    assert PATHS_BENCH, "docs/bench/paths-*.json is committed with the paths page"
    page = tmp_path / "paths.md"
    before, after = "# Paths\r\n\nintro\n\n", "\n\n## More\n"
    page.write_bytes((before + bench_tables.PATHS_BEGIN + "\nold\n" + bench_tables.PATHS_END + after).encode())
    args = ["--paths", str(PATHS_BENCH[0]), "--paths-doc", str(page)]
    assert bench_tables.main(args) == 0
    once = page.read_bytes()
    assert once.startswith((before + bench_tables.PATHS_BEGIN).encode()) and once.endswith((bench_tables.PATHS_END + after).encode())
    assert b"old" not in once and b"| ours (`solve_path`) |" in once
    assert bench_tables.main(args) == 0 and page.read_bytes() == once


PATHS_BENCH = sorted((ROOT / "docs" / "bench").glob("paths-*.json"))


def test_the_paths_table_holds_the_bench_runs_figures_and_the_page_holds_it():
    import json

    assert PATHS_BENCH, "docs/bench/paths-*.json is committed with the paths page"
    path = PATHS_BENCH[0]
    p = json.loads(path.read_text())["paths"]
    md = "\n".join(bench_tables.paths_table(p)) + "\n"
    o, t = p["ours"], p["trac_ik"]
    assert f"| ours (`solve_path`) | {o['continuous']} (with an alternative: {o['continuous_or_alternative']}) |" in md
    assert f"| TRAC-IK Distance, seeded with the answer before | {t['continuous']} | {t['flips']} " in md
    assert o["breaks"] == sum(o["break_reasons"].values())
    assert f"{t['us_per_point'] / o['us_per_point']:.3g}x" in md
    _pages_hold(path, md, ("docs/paths.md",), bench_tables.PATHS_BEGIN, bench_tables.PATHS_END)
