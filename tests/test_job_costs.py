"""What every job pays before it works (issue 31, "less fixed cost per job"): reading the experiment file does not
load jsonschema's Lark-compiled "iri" checker, and counting a model's weights on the meta device does not import
torch._dynamo. Each is over a second of CPU in every job; the counts themselves stay exact."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from lego.base.presets import resolve
from lego.model.legoformer import LegoFormer, weight_bytes


def _modules_after(code: str) -> set[str]:
    """The modules a fresh interpreter has loaded after running `code` (a None entry blocks an import: not loaded)."""
    listing = "\nimport sys; print(' '.join(k for k, v in sys.modules.items() if v is not None))"
    out = subprocess.run([sys.executable, "-c", code + listing],
                         capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_reading_the_experiment_file_leaves_out_the_iri_format_checker():
    loaded = _modules_after("from lego.experiments import experiment_file\nexperiment_file.load(None)")
    assert "jsonschema" in loaded  # it still validates with jsonschema
    assert "rfc3987_syntax" not in loaded and "lark" not in loaded


def test_jsonschema_imported_first_keeps_its_format_checkers():
    """The guard applies only where lego loads jsonschema itself: a process that imported it first is left as it is."""
    loaded = _modules_after("import jsonschema\nfrom lego.experiments import experiment_file")
    expected = _modules_after("import jsonschema")
    assert ("rfc3987_syntax" in loaded) == ("rfc3987_syntax" in expected)


@pytest.mark.parametrize("preset", ["small", "small-s", "tiny"])
def test_counting_a_models_weights_does_not_import_dynamo(preset):
    loaded = _modules_after("from lego.base.presets import resolve\nfrom lego.model.legoformer import weight_bytes\n"
                            f"weight_bytes(resolve({preset!r}, []))")
    assert "torch._dynamo" not in loaded


@pytest.mark.parametrize("setting", ["small", "small-s", "tiny", "small:scheme=naive", "small:scheme=naive_full",
                                     "small:share_layers=true"])
def test_the_meta_count_equals_the_built_models_bytes(setting):
    preset, _, rest = setting.partition(":")
    cfg = resolve(preset, [rest] if rest else [])
    model = LegoFormer(cfg)
    tensors = [*model.parameters(), *model.buffers()]
    assert weight_bytes(cfg) == sum(t.numel() * t.element_size() for t in tensors)
    assert all(t.device == torch.device("cpu") for t in tensors)
