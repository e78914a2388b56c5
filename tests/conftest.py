"""Shared test set-up.

One torch thread: the suites' tensors are tiny, and with two OpenMP threads on a 2-core machine
whose other core is busy, small ops get 10-50x slower (threads spin waiting for each other).
"""

import os
import subprocess
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # for subprocesses (CLI runs, notebook kernels)

import torch  # noqa: E402

torch.set_num_threads(1)


import pytest  # noqa: E402


@pytest.fixture(scope="module")
def data(request, tmp_path_factory):
    """A dataset in the 3D-R2N2 layout, one per test module: 3 categories x (train, val, test) objects,
    (1, 1, 1) unless the module sets DATA_OBJECTS = (n_train, n_val, n_test)."""
    from data_fixtures import make_r2n2_dataset

    n_train, n_val, n_test = getattr(request.module, "DATA_OBJECTS", (1, 1, 1))
    return make_r2n2_dataset(tmp_path_factory.mktemp("r2n2"), n_train=n_train, n_val=n_val, n_test=n_test)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """An untrained `tiny` model.pt."""
    from lego.base.presets import resolve
    from lego.engine.checkpoint import save_model
    from lego.model import build_model

    cfg = resolve("tiny")
    return save_model(tmp_path_factory.mktemp("ckpt") / "model.pt", build_model(cfg), cfg, preset="tiny")


@pytest.fixture(scope="session")
def chromium() -> str:
    """The path of a headless Chromium (scripts/ensure-chromium.sh installs one if it can); skips without one."""
    script = Path(__file__).resolve().parents[1] / "scripts" / "ensure-chromium.sh"
    res = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=900)
    if res.returncode != 0 or not res.stdout.strip():
        pytest.skip(f"headless Chromium unavailable: {res.stderr.strip() or 'ensure-chromium.sh found none'}")
    return res.stdout.strip().splitlines()[-1]
