"""Training: warm-up schedule, view-count batching, determinism, exact resume, NaN stop (tiny preset)."""

from __future__ import annotations

import csv
import math

import pytest
import pytorch_lightning as pl
import torch

from lego.base.errors import ConfigError
from lego.base.presets import resolve
from lego.compute.losses import NonFiniteLossError
from lego.engine.lit import LitLegoFormer, lr_factor
from lego.engine.train import fit

# 9 training objects, batch 4 -> 2 batches per epoch, so step 3 and step 5 are mid-epoch
BASE = ["batch_size=4", "val_every_steps=3", "log_every_steps=1", "train_views=0", "train_views_low=1",
        "train_views_high=6"]
KW = dict(preset="tiny", progress=False, model_summary=False)


DATA_OBJECTS = (3, 1, 1)  # per category: train, val, test (the `data` fixture of conftest)


def lr_trace(opt, sched, steps: int) -> list[float]:
    """The learning rate of each of `steps` optimizer steps under the scheduler."""
    lrs = []
    for _ in range(steps):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return lrs


class Recorder(pl.Callback):
    """What every training step saw: (global step, view count, model ids, views of sample 0)."""

    def __init__(self):
        self.seen = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen.append((trainer.global_step, batch["images"].shape[1], tuple(batch["model_id"]),
                          tuple(batch["views"][0].tolist())))


class Crash(Exception):
    pass


class CrashAt(pl.Callback):
    def __init__(self, step):
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            raise Crash(f"simulated kill before step {self.step}")


def weights(path):
    return torch.load(path, weights_only=True)["state_dict"]


def max_diff(a, b):
    assert a.keys() == b.keys()
    return max((a[k].double() - b[k].double()).abs().max().item() for k in a)


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------ schedule
def test_warmup_schedule_follows_reference():
    cfg = resolve("tiny", ["warmup_steps=10", "lr=0.01"])
    lit = LitLegoFormer(cfg)
    conf = lit.configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    assert isinstance(opt, torch.optim.Adagrad) and conf["lr_scheduler"]["interval"] == "step"
    lrs = lr_trace(opt, sched, 25)
    assert lrs[0] == pytest.approx(0.001)  # (0 + 1) / 10
    assert lrs[5] == pytest.approx(0.006)  # warmup / 2
    assert lrs[9] == pytest.approx(0.01) and lrs[10] == pytest.approx(0.01)  # warmup reached
    assert lrs[24] == pytest.approx(0.01)  # constant afterwards, no decay
    assert all(a <= b for a, b in zip(lrs, lrs[1:]))
    assert lr_factor(3, 0) == 1.0


def test_cosine_schedule_decays_to_zero_after_warmup():
    cfg = resolve("tiny", ["warmup_steps=10", "lr=0.01", "lr_schedule=cosine", "max_steps=30"])
    conf = LitLegoFormer(cfg).configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    lrs = lr_trace(opt, sched, 32)
    assert lrs[0] == pytest.approx(0.001) and lrs[10] == pytest.approx(0.01)  # the same warm-up
    assert lrs[20] == pytest.approx(0.005)  # half way down the cosine
    assert lrs[30] == pytest.approx(0.0, abs=1e-12) and lrs[31] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:]))  # never rises again


def test_cosine_schedule_needs_a_step_limit():
    with pytest.raises(ConfigError, match="max_steps"):
        resolve("tiny", ["lr_schedule=cosine", "max_steps=-1"])
    with pytest.raises(ConfigError, match="lr_schedule"):
        resolve("tiny", ["lr_schedule=linear"])


def test_frozen_backbone_is_not_optimised():
    lit = LitLegoFormer(resolve("tiny", ["backbone=vgg16", "image_size=56", "m_channels=4"]))
    params = {id(p) for g in lit.configure_optimizers()["optimizer"].param_groups for p in g["params"]}
    assert not any(id(p) in params for p in lit.model.embedding.stem.parameters())


# ------------------------------------------------------------------------------ runs
def test_view_counts_determinism_and_logged_lr(data, tmp_path):
    cfg = resolve("tiny", BASE + ["max_steps=6"])
    rec1, rec2 = Recorder(), Recorder()
    fit(cfg, data, tmp_path / "a", callbacks=[rec1], **KW)
    fit(cfg, data, tmp_path / "b", callbacks=[rec2], **KW)
    # drawn per batch from [1, 6): one count per batch (a tensor), varying across batches
    counts = [v for _, v, _, _ in rec1.seen]
    assert all(1 <= v < 6 for v in counts) and len(set(counts)) > 1
    assert all(len(set(views)) == len(views) for *_, views in rec1.seen)  # distinct views per sample
    # same seed, same data -> the same batches, metrics and weights
    assert rec1.seen == rec2.seen
    assert rows(tmp_path / "a" / "metrics.csv") == rows(tmp_path / "b" / "metrics.csv")
    assert max_diff(weights(tmp_path / "a" / "model.pt"), weights(tmp_path / "b" / "model.pt")) == 0.0
    logged = {int(r["step"]): float(r["lr"]) for r in rows(tmp_path / "a" / "metrics.csv") if r.get("lr")}
    assert logged[0] == pytest.approx(0.001) and logged[4] == pytest.approx(0.005)  # stepped per optimizer step
    assert any(r.get("val_iou") for r in rows(tmp_path / "a" / "metrics.csv"))
    # a different seed draws other batches
    rec3 = Recorder()
    fit(resolve("tiny", BASE + ["max_steps=2", "seed=1"]), data, tmp_path / "c", callbacks=[rec3], **KW)
    assert rec3.seen != rec1.seen[:2]


def test_fixed_train_views(data, tmp_path):
    rec = Recorder()
    fit(resolve("tiny", ["batch_size=4", "train_views=3", "max_steps=2", "val_every_steps=100"]), data,
        tmp_path / "r", callbacks=[rec], **KW)
    assert [v for _, v, _, _ in rec.seen] == [3, 3]


@pytest.mark.parametrize("extra", [[], ["ema_decay=0.5"], ["dropout=0.3"]], ids=["plain", "weight-average", "dropout"])
def test_resume_equals_uninterrupted(data, tmp_path, extra):
    cfg = resolve("tiny", BASE + extra + ["max_steps=8"])
    full = Recorder()
    fit(cfg, data, tmp_path / "full", callbacks=[full], **KW)

    # killed before step 5: the last checkpoint is from step 3 (mid-epoch); resume runs 3..7 again
    with pytest.raises(Crash):
        fit(cfg, data, tmp_path / "killed", callbacks=[CrashAt(5)], **KW)
    resumed = Recorder()
    fit(cfg, data, tmp_path / "killed", resume=True, callbacks=[resumed], **KW)
    assert resumed.seen == full.seen[3:]
    assert max_diff(weights(tmp_path / "full" / "model.pt"), weights(tmp_path / "killed" / "model.pt")) < 1e-6

    # a finished 5-step run extended to 8 steps (with ema_decay, its average goes on from the checkpoint's)
    fit(resolve("tiny", BASE + extra + ["max_steps=5"]), data, tmp_path / "extended", **KW)
    more = Recorder()
    fit(cfg, data, tmp_path / "extended", resume=True, callbacks=[more], **KW)
    assert more.seen == full.seen[5:]
    assert max_diff(weights(tmp_path / "full" / "model.pt"), weights(tmp_path / "extended" / "model.pt")) < 1e-6
    # the killed run's rows from step 3 on were replaced, not duplicated
    assert rows(tmp_path / "killed" / "metrics.csv") == rows(tmp_path / "full" / "metrics.csv")


def test_periodic_checkpoint_resumes_a_run_that_never_validates(data, tmp_path):
    """val_every_steps beyond the run (as `small`'s 100,000): the periodic checkpoint (here after every batch) still
    lets a run killed before step 5 resume there, with the weights, average and metrics of an uninterrupted run."""
    cfg = resolve("tiny", BASE[:1] + ["val_every_steps=100000"] + BASE[2:] + ["ema_decay=0.5", "max_steps=8"])
    full = Recorder()
    fit(cfg, data, tmp_path / "full", callbacks=[full], **KW)
    with pytest.raises(Crash):
        fit(cfg, data, tmp_path / "killed", callbacks=[CrashAt(5)], checkpoint_every_s=0, **KW)
    from lego.engine.train import last_checkpoint_step

    assert last_checkpoint_step(tmp_path / "killed" / "checkpoints" / "last.ckpt") == 5
    resumed = Recorder()
    fit(cfg, data, tmp_path / "killed", resume=True, callbacks=[resumed], **KW)
    assert resumed.seen == full.seen[5:]
    ours, theirs = weights(tmp_path / "full" / "model.pt"), weights(tmp_path / "killed" / "model.pt")
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert rows(tmp_path / "killed" / "metrics.csv") == rows(tmp_path / "full" / "metrics.csv")


def test_periodic_checkpoint_waits_its_interval(data, tmp_path):
    """With the default interval a run of seconds saves last.ckpt only at its end (no save per step)."""
    saves = []

    class CountSaves(pl.Callback):
        def on_save_checkpoint(self, trainer, pl_module, checkpoint):
            saves.append(int(trainer.global_step))

    fit(resolve("tiny", BASE[:1] + ["val_every_steps=100000", "max_steps=6"]), data, tmp_path / "r",
        callbacks=[CountSaves()], **KW)
    assert saves and set(saves) == {6}  # the end's saves (Lightning's and fit's), none before


class RawWeights(pl.Callback):
    """The model's own weights after every optimizer step."""

    def __init__(self):
        self.after_step = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.after_step.append({k: v.detach().clone() for k, v in pl_module.model.state_dict().items()})


def test_weight_average_is_what_training_delivers(data, tmp_path):
    from lego.engine.checkpoint import load_model

    decay = 0.3  # below the warm-up's (1 + n) / (10 + n) from the third update on
    raw = RawWeights()
    path = fit(resolve("tiny", BASE + ["max_steps=4", f"ema_decay={decay}"]), data, tmp_path / "r", callbacks=[raw], **KW)
    expected = dict(raw.after_step[0])  # the average starts at the weights after the first step
    for n, state in enumerate(raw.after_step[1:], start=1):  # n updates so far; decay warmed up as (1 + n) / (10 + n)
        d = min(decay, (1 + n) / (10 + n))
        expected = {k: d * expected[k] + (1 - d) * v if v.is_floating_point() else v for k, v in state.items()}
    delivered = weights(path)
    floats = [k for k, v in delivered.items() if v.is_floating_point()]
    assert max(float((delivered[k] - expected[k]).abs().max()) for k in floats) < 1e-6
    last = raw.after_step[-1]
    assert max(float((delivered[k] - last[k]).abs().max()) for k in floats) > 1e-4  # not the last weights
    from_ckpt, _ = load_model(tmp_path / "r" / "checkpoints" / "last.ckpt", "tiny")  # a Lightning checkpoint too
    assert max(float((from_ckpt.state_dict()[k] - delivered[k]).abs().max()) for k in floats) == 0.0
    with pytest.raises(ConfigError, match="ema_decay"):
        resolve("tiny", ["ema_decay=1"])


def test_run_folder_contents(data, tmp_path):
    import json

    from lego.engine.checkpoint import load_model

    path = fit(resolve("tiny", ["batch_size=4", "max_steps=2", "val_every_steps=1"]), data, tmp_path / "r", **KW)
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert saved["preset"] == "tiny" and saved["config"]["max_steps"] == 2 and saved["git_commit"]
    raw = torch.load(path, weights_only=True)
    assert raw["preset"] == "tiny" and raw["global_step"] == 2
    model, cfg = load_model(tmp_path / "r" / "checkpoints" / "last.ckpt", "tiny")  # Lightning checkpoint
    assert max_diff(model.state_dict(), raw["state_dict"]) == 0.0 and not model.training


def test_nan_loss_stops_with_step(data, tmp_path, monkeypatch, capsys):
    from lego.commands.cli import main
    from lego.model.legoformer import LegoFormer

    decode = LegoFormer.decode  # what every training step calls, on images or on cached features
    calls = {"n": 0}

    def poisoned(self, tokens, target=None, return_attention=False, for_loss=False):
        out = decode(self, tokens, target, return_attention, for_loss)
        if self.training:
            calls["n"] += 1
            if calls["n"] == 3:  # the third training step
                for key in ("volume", "volume_sum"):  # what the loss reads (the unclipped sum for scheme lego)
                    if key in out:
                        out[key] = out[key] * math.nan
        return out

    monkeypatch.setattr(LegoFormer, "decode", poisoned)
    with pytest.raises(NonFiniteLossError, match=r"NaN|nan") as err:
        fit(resolve("tiny", ["batch_size=4", "max_steps=5", "val_every_steps=100"]), data, tmp_path / "r", **KW)
    assert "global step 2" in str(err.value)

    calls["n"] = 0
    code = main(["train", "--preset", "tiny", "--data", str(data), "--out", str(tmp_path / "cli"), "--no-progress",
                 "--set", "batch_size=4", "--set", "max_steps=5", "--set", "val_every_steps=100"])
    lines = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert code == 1 and len(lines) == 1 and "nan" in lines[0].lower() and "global step 2" in lines[0]
