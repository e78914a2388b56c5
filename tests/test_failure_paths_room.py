"""No room to write (issue 25, item 7): a full disk, a quota or the file-size limit is one line naming the file,
exit status 1, never a raw OSError/RuntimeError traceback, and nothing half-written is left in the file's place.
The file-size limit is real (RLIMIT_FSIZE in a child process; Python ignores SIGXFSZ, so writes get EFBIG);
a full disk is simulated by the errno it raises.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import pytest
from cli_helpers import assert_one_line, run

from lego.base import atomic
from lego.base.errors import WriteError

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE")


def _limited(limit: int):
    def preexec():
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


def _lego(argv, limit: int, cwd) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "lego", *map(str, argv)], capture_output=True, text=True, timeout=300,
                          env=env, cwd=cwd, preexec_fn=_limited(limit))


def test_synth_under_a_file_size_limit(tmp_path):
    done = _lego(["data", "synth", "--out", "D", "--objects-per-category", "1", "--workers", "1"], 4096, tmp_path)
    err = [line for line in done.stderr.splitlines() if line.strip() and not line.startswith("synth: ")]
    assert done.returncode == 1, done.stderr[-2000:]
    assert_one_line(err, ".png: cannot be written", "file-size limit")
    assert not (tmp_path / "D").exists()  # only D.partial, which the next run starts again from scratch


def test_train_under_a_file_size_limit(data, tmp_path):
    done = _lego(["train", "--preset", "tiny", "--set", "accelerator=cpu", "--no-progress", "--data", data,
                  "--out", "R"], 100_000, tmp_path)
    err = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, done.stderr[-2000:]
    assert_one_line(err, "model.pt: cannot be written", "file-size limit (ulimit -f) is 100000 bytes")
    leftovers = [p.name for p in (tmp_path / "R").rglob("*") if ".tmp" in p.name]
    assert leftovers == []


@pytest.mark.parametrize("code, words", [(errno.ENOSPC, "no space left"), (errno.EDQUOT, "the disk quota")])
def test_a_full_disk_is_one_line(capsys, monkeypatch, data, tmp_path, code, words):
    target = tmp_path / "r.json"
    with pytest.raises(WriteError, match=f"{target}: cannot be written .{words}"):
        with atomic.atomic_path(target):
            raise OSError(code, os.strerror(code))
    assert not target.exists() and not list(tmp_path.iterdir())

    import lego.engine.evaluate

    def full(*args, **kwargs):
        raise OSError(code, os.strerror(code), str(target))  # a write outside lego.base.atomic

    monkeypatch.setattr(lego.engine.evaluate, "write_results", full)
    monkeypatch.setattr(lego.engine.evaluate, "evaluate", lambda *a, **k: {"overall": {}})
    from lego.base.presets import resolve
    from lego.engine.checkpoint import save_model
    from lego.model import build_model

    cfg = resolve("tiny")
    ckpt = save_model(tmp_path / "m.pt", build_model(cfg), cfg)
    code_, err, _ = run(capsys, "eval", "--ckpt", ckpt, "--data", data, "--views", "1", "--device", "cpu",
                        "--out", target)
    assert code_ == 1
    assert_one_line(err, f"{target}: cannot be written", words)
