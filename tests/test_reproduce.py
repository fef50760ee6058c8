"""`mnn reproduce --check`: the deterministic figures of a report against the
committed tolerance band (configs/reproduce-band.json)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest


from mnn_torch.paper.reproduce import BAND_ABS, BAND_REL, BAND_SPREAD, check_report, deterministic_figures, make_band
from cli_call import call

ROOT = Path(__file__).resolve().parents[1]
BAND = ROOT / "configs" / "reproduce-band.json"
AMD_REPORT = ROOT / "docs" / "reports" / "reproduce-seed0-amd.json"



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
                "ablation.abl_previous_d0_nodi_om.sset", "ours.singular.tracking.X3.pinv.unstable",
                "ours.singular.tracking.X1.neural.max_dev_m"):
        assert key in figs, key
    assert len(band["made_from"]) >= 4  # several seeds and machines
    # the band is the one `make band` writes from the committed runs
    runs = sorted((ROOT / "docs" / "reports").glob("*.json"))
    assert json.loads(json.dumps(make_band([json.loads(p.read_text()) for p in runs]))) == band
    for key, f in figs.items():
        if "equals" in f:
            assert isinstance(f["equals"], bool), key
            continue
        v = sorted(f["values"])
        assert len(v) == len(band["made_from"]), key
        w = band["spread"] * (v[-1] - v[0])
        assert f["reference"] == v[(len(v) - 1) // 2], key
        assert f["max"] == pytest.approx(v[-1] + w + band["rel"] * abs(v[-1]) + band["abs"], rel=1e-12, abs=1e-15), key
        assert f["min"] == pytest.approx(v[0] - w - band["rel"] * abs(v[0]) - band["abs"], rel=1e-12, abs=1e-15), key
    # the deviations of a controller that diverges are not checked: only its flag
    assert figs["ours.singular.tracking.X3.pinv.unstable"] == {"equals": True}
    assert "ours.singular.tracking.X3.pinv.final_error_m" not in figs
    # every run the band was made from is below the paper's Table 1
    assert max(figs["ours.paper.sse"]["values"]) < 0.05 and max(figs["ours.paper.sset"]["values"]) < 0.08


def test_the_committed_band_passes_a_report_from_an_amd_cpu_and_fails_broken_figures():
    """The band holds across machines: the report of a run on an AMD CPU (whose
    single-run band failed 10 figures) passes; a run whose SSE doubled, whose
    neural E3 deviation grew 5x, or whose stable controller went unstable fails."""
    band = json.loads(BAND.read_text())
    amd = json.loads(AMD_REPORT.read_text())
    assert check_report(amd, band) == []
    broken = copy.deepcopy(amd)
    broken["ours"]["paper"]["sse"] *= 2
    broken["ours"]["singular"]["tracking"]["X2"]["neural"]["max_dev_m"] *= 5
    broken["ours"]["singular"]["tracking"]["X1"]["dls"]["unstable"] = True
    bad = check_report(broken, band)
    assert [b.split(":")[0] for b in bad] == ["ours.paper.sse", "ours.singular.tracking.X1.dls.unstable",
                                              "ours.singular.tracking.X2.neural.max_dev_m"]


def test_a_band_over_seeds_is_their_spread_widened_and_leaves_out_what_they_disagree_on():
    a, b, c = _report(sse=0.040), _report(sse=0.050), _report(sse=0.045, unstable=True)
    band = make_band([a, b, c])
    f = band["figures"]["ours.paper.sse"]
    assert f["values"] == [0.040, 0.050, 0.045] and f["reference"] == 0.045
    assert f["min"] == pytest.approx(0.040 - BAND_SPREAD * 0.010 - BAND_REL * 0.040 - BAND_ABS)
    assert f["max"] == pytest.approx(0.050 + BAND_SPREAD * 0.010 + BAND_REL * 0.050 + BAND_ABS)
    # rmrc went unstable in one run: neither its flag nor its numbers are checked
    assert "ours.singular.tracking.X1.rmrc.unstable" in band["unchecked"]
    assert "ours.singular.tracking.X1.rmrc.max_dev_m" in band["unchecked"]
    assert not any(k.startswith("ours.singular.tracking.X1.rmrc") for k in band["figures"])
    assert check_report(_report(sse=0.045), band) == [] and check_report(_report(sse=0.045, unstable=True), band) == []
    assert check_report(_report(sse=0.080), band)[0].startswith("ours.paper.sse: ")
    # a NaN figure is never inside
    assert check_report(_report(sse=float("nan")), band)[0].startswith("ours.paper.sse: nan outside")
    # a run that diverges reports its flag only (its deviation is chaotic)
    assert "ours.singular.tracking.X1.rmrc.max_dev_m" not in deterministic_figures(c)
    assert deterministic_figures(c)["ours.singular.tracking.X1.rmrc.unstable"] is True
    # the flat figures of a run stand for its report
    flat = make_band([{"figures": deterministic_figures(a), "seed": 0, "machine": {}}, b, c])
    assert flat["figures"] == band["figures"]
    with pytest.raises(ValueError):
        make_band([])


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
    code, out, err = call(["reproduce", "--check", "--report", report, "--report", report, "--band", band])
    assert code == 2 and "--check takes one --report" in err
    # a band over several reports, each row's values those of the reports in order
    other = tmp_path / "other.json"
    other.write_text(json.dumps(_report(sse=2.0)))
    code, out, err = call(["reproduce", "--report", report, "--report", other, "--write-band", band])
    assert code == 0 and json.loads(band.read_text())["figures"]["ours.paper.sse"]["values"] == [1.0, 2.0]
    other.write_text(json.dumps({"ours": 1}))
    code, out, err = call(["reproduce", "--report", report, "--report", other, "--write-band", band])
    assert code == 2 and len(err.splitlines()) == 1 and "not a report" in err
