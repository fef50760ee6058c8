"""Fixtures and helpers shared by the test files.

What is here is what several files defined the same way:

- ``ROOT``, ``DEBUG`` (configs/debug.yaml) and ``debug_config(*overrides)``,
  that preset with ``--set`` style overrides;
- ``cache_dir(tmp_path_factory)``: the one dataset cache of a test session
  (``<basetemp>/mnn-cache``), and the ``mnn_cache`` fixture pointing
  ``MNN_CACHE`` at it for one test (a file opts in with
  ``pytestmark = pytest.mark.usefixtures("mnn_cache")``);
- ``train_run(...)``: a tiny training run in a folder of its own, for the
  module-scoped trained-model fixtures of the files (each keeps its own
  fixture, with its own overrides and scope);
- ``sets``: the debug preset's (train, test) datasets, built once per module
  (a file with a ``sets`` fixture of its own keeps it: the nearer one wins).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mnn_torch.config import load_config
from mnn_torch.data.build import build_datasets

ROOT = Path(__file__).resolve().parents[1]
DEBUG = ROOT / "configs" / "debug.yaml"


def debug_config(*overrides: str):
    """configs/debug.yaml with ``key=value`` overrides, as ``mnn --set`` takes them."""
    return load_config(DEBUG, list(overrides))


def cache_dir(tmp_path_factory) -> Path:
    """The dataset cache shared by the tests of one session."""
    return tmp_path_factory.getbasetemp() / "mnn-cache"


@pytest.fixture
def mnn_cache(monkeypatch, tmp_path_factory) -> Path:
    """``MNN_CACHE`` set to the session's shared cache for one test."""
    path = cache_dir(tmp_path_factory)
    monkeypatch.setenv("MNN_CACHE", str(path))
    return path


def train_run(tmp_path_factory, name: str, cfg, data_dir: Path | None = None) -> Path:
    """Build ``cfg``'s datasets (through the shared cache; also written to
    ``data_dir`` when given) and train it into a fresh folder ``name``;
    returns that folder. For module-scoped fixtures, which cannot use the
    function-scoped ``monkeypatch``."""
    from mnn_torch.train.trainer import train

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MNN_CACHE", str(cache_dir(tmp_path_factory)))
        tr, te, _ = build_datasets(cfg) if data_dir is None else build_datasets(cfg, out_dir=data_dir)
        out = tmp_path_factory.mktemp(name)
        train(cfg, tr, te, out, make_plot=False)
    return out


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """The debug preset's (train, test) datasets."""
    train_ds, test_ds, _ = build_datasets(debug_config(), cache_dir=cache_dir(tmp_path_factory))
    return train_ds, test_ds
