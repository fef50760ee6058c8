"""`mnn reproduce --check`: the deterministic figures of a report against the
committed tolerance band (configs/reproduce-band.json)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest


from mnn_torch.reproduce import BAND_ABS, BAND_REL, check_report, deterministic_figures, make_band
from cli_call import call

ROOT = Path(__file__).resolve().parents[1]
BAND = ROOT / "configs" / "reproduce-band.json"



def _report(sse=0.046, dev=0.0004, unstable=False):
    """A report with the structure `mnn reproduce` writes (the figures that matter)."""
    line = {"neural": {"max_error_m": 0.0193, "rms_error_m": 0.0107, "max_abs_z": 0.0297, "final_error_m": 0.01}}
    case = {"rmrc": {"max_dev_m": dev, "final_error_m": 0.001, "unstable": unstable, "rms_dev_m": 0.0001},
            "path": {"cond_JF_max": 31.8}}
    paper = {"sse": sse, "sset": 0.0421, "sset_outside": 0.9, "position_error_m": {"median": 0.0109}, "tracking": {"line": line}}
    singular = {"sse": 0.0386, "sset": 0.0336, "sset_outside": 0.5, "position_error_m": {"median": 0.01}, "tracking": {"X1": case}}
    return {
        "ours": {"paper": paper, "singular": singular},
        "training": {"paper": {"iterations": 15000}, "singular": {"iterations": 15000}},
        "ablation": [{"name": "abl_fixed_d0_nodi", "sse": 0.102, "sset": 0.0722}],
        "optimizers": [{"name": "opt_adam", "sse": 0.08, "wall_s": 60.0}],
        "wall_s": 330.0,
        "machine": {"cpus": 2},
    }




def test_deterministic_figures_leave_out_wall_times_and_the_optimizer_race():
    figs = deterministic_figures(_report())
    assert figs["ours.paper.sse"] == 0.046 and figs["ours.paper.sset_outside"] == 0.9
    assert figs["ours.singular.tracking.X1.rmrc.unstable"] is False
    assert figs["ablation.abl_fixed_d0_nodi.sset"] == 0.0722
    assert not any("wall" in k or "opt_" in k or "cond_JF" in k or "path" in k.split(".") for k in figs)


def test_band_accepts_its_own_report_and_fails_a_figure_that_moved_out():
    rep = _report()
    band = make_band(rep)
    assert check_report(rep, band) == []
    # inside the band: a small drift passes
    assert check_report(_report(sse=0.046 * (1 + 0.5 * BAND_REL)), band) == []
    # a regression of more than the band fails, naming the figure and the band
    bad = check_report(_report(sse=0.046 * (1 + 2 * BAND_REL)), band)
    assert len(bad) == 1 and bad[0].startswith("ours.paper.sse: ") and "outside" in bad[0]
    # the absolute floor: a tiny figure may move by BAND_ABS
    assert check_report(_report(dev=0.0004 + 0.9 * BAND_ABS), band) == []
    assert check_report(_report(dev=0.0004 + 0.3 * 0.0004 + 1.1 * BAND_ABS), band) != []
    # a stability flag must match exactly
    assert check_report(_report(unstable=True), band) == ["ours.singular.tracking.X1.rmrc.unstable: True, expected False"]
    # a figure the report lost
    gone = copy.deepcopy(rep)
    del gone["ours"]["paper"]["sset_outside"]
    assert check_report(gone, band) == ["ours.paper.sset_outside: missing from the report"]


def test_the_committed_band_is_well_formed_and_covers_table_1():
    band = json.loads(BAND.read_text())
    figs = band["figures"]
    for key in ("ours.paper.sse", "ours.paper.sset", "ours.paper.sset_outside", "ours.singular.sse",
                "ours.paper.tracking.line.neural.max_error_m", "ablation.abl_fixed_d0_nodi_om.sse",
                "ablation.abl_previous_d0_nodi_om.sset"):
        assert key in figs, key
    for key, f in figs.items():
        if "equals" in f:
            assert isinstance(f["equals"], bool), key
        else:
            assert f["min"] < f["reference"] < f["max"], key
            assert f["max"] - f["reference"] == pytest.approx(band["rel"] * abs(f["reference"]) + band["abs"], rel=1e-9)
    # the committed reference is the Table 1 the README quotes: below the paper's 0.05 / 0.08
    assert figs["ours.paper.sse"]["reference"] < 0.05 and figs["ours.paper.sset"]["reference"] < 0.08


def test_cli_check_of_a_report_exits_0_inside_1_outside_2_for_a_bad_band(tmp_path):
    rep, band = _report(), tmp_path / "band.json"
    report = tmp_path / "report.json"
    report.write_text(json.dumps(rep))
    code, out, err = call(["reproduce", "--report", report, "--write-band", band])
    assert code == 0 and band.exists()
    code, out, err = call(["reproduce", "--check", "--report", report, "--band", band])
    assert code == 0 and "inside the band" in out and err == ""
    report.write_text(json.dumps(_report(sse=1.0)))
    code, out, err = call(["reproduce", "--check", "--report", report, "--band", band])
    assert code == 1 and "ours.paper.sse" in out
    assert len(err.splitlines()) == 1 and err.startswith("error: 1 of ") and "ours.paper.sse" in err
    for bad_band in (tmp_path / "missing.json", report.with_name("junk.json")):
        if bad_band.name == "junk.json":
            bad_band.write_text("{not json")
        code, out, err = call(["reproduce", "--check", "--report", report, "--band", bad_band])
        assert code == 2 and len(err.splitlines()) == 1 and err.startswith("error: ")
    code, out, err = call(["reproduce", "--report", report])
    assert code == 2 and "--report needs --check" in err
