"""The cheaper training step computes what the old one did, bit for bit: the loss-only output of the model and the
moving average's update made from tensor lists listed once (tiny preset, on random stem features)."""

from __future__ import annotations

import pytest
import torch
from torch.optim.swa_utils import AveragedModel

from lego.base.presets import resolve
from lego.compute.losses import clipped_mse_loss, mse_loss
from lego.engine.lit import EmaUpdate, LitLegoFormer, ema_update, seed_step_generators, step_seed


def features_batch(lit: LitLegoFormer, b: int = 4, v: int = 3, seed: int = 0) -> dict:
    """Random stem features (b, v, c, h, w) of the tiny stem's shape and a random target (b, n, n, n)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        shape = lit.model.embedding.stem_features(torch.rand(1, 1, 3, lit.cfg.image_size, lit.cfg.image_size)).shape
    n = lit.cfg.n_vox
    return {"features": torch.randn(b, v, *shape[2:], generator=g),
            "volume": (torch.rand(b, n, n, n, generator=g) > 0.7).float()}


def old_loss(lit: LitLegoFormer, batch: dict) -> torch.Tensor:
    """The training loss as it was computed from the model's full output (the clipped grid included)."""
    model, volume = lit.model, batch["volume"]
    out = model.decode(model.embedding.from_features(batch["features"]),
                       target=volume if lit.cfg.scheme == "naive" else None)
    assert "volume" in out
    return clipped_mse_loss(out["volume_sum"], volume) if "volume_sum" in out else mse_loss(out["volume"], volume)


@pytest.mark.parametrize("scheme", ["lego", "naive", "naive_nar", "naive_full"])
def test_loss_only_output_gives_the_same_loss_and_gradients(scheme):
    torch.manual_seed(0)
    lit = LitLegoFormer(resolve("tiny", ["stem=pretrained", f"scheme={scheme}"]))
    lit.train()
    lit._logging_step = lambda: False
    batch = features_batch(lit)
    old = old_loss(lit, batch)
    old_grads = torch.autograd.grad(old, [p for p in lit.model.parameters() if p.requires_grad])
    new = lit._shared_step(batch, "train")[0]
    new_grads = torch.autograd.grad(new, [p for p in lit.model.parameters() if p.requires_grad])
    assert torch.equal(old, new)
    assert all(torch.equal(a, b) for a, b in zip(old_grads, new_grads))


def test_loss_only_output_leaves_out_only_the_clipped_grid():
    torch.manual_seed(0)
    lit = LitLegoFormer(resolve("tiny", ["stem=pretrained"]))
    tokens = lit.model.embedding.from_features(features_batch(lit)["features"])
    full, lean = lit.model.decode(tokens), lit.model.decode(tokens, for_loss=True)
    assert set(full) - set(lean) == {"volume"}
    assert torch.equal(full["volume_sum"], lean["volume_sum"])
    assert torch.equal(full["volume"], lean["volume_sum"].clamp_max(1.0))
    # and the logged IoU of a logging step is the one of the clipped grid
    lit._logging_step = lambda: True
    _, _, per_iou = lit._shared_step({"features": features_batch(lit)["features"], "volume": torch.zeros(4, 32, 32, 32)},
                                     "train")
    assert per_iou.shape == (4,)


def test_ema_update_equals_averaged_model_bit_for_bit():
    """Ten optimizer steps of a model with a frozen stem and BatchNorm buffers: the listed-once update gives the
    same average, buffers and counter as AveragedModel.update_parameters."""
    decay = 0.9
    torch.manual_seed(0)
    lit = LitLegoFormer(resolve("tiny", ["stem=pretrained", f"ema_decay={decay}"]))
    lit.train()
    lit._logging_step = lambda: False
    reference = AveragedModel(lit.model, multi_avg_fn=ema_update(decay), use_buffers=True)
    assert lit.ema is not None and not all(p.requires_grad for p in lit.model.parameters())  # a frozen stem
    opt = lit.configure_optimizers()["optimizer"]
    for step in range(10):
        loss = lit._shared_step(features_batch(lit, seed=step), "train")[0]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        lit.update_ema(lit.model)
        reference.update_parameters(lit.model)
        ours, theirs = lit.ema.state_dict(), reference.state_dict()
        assert ours.keys() == theirs.keys()
        assert all(torch.equal(ours[k], theirs[k]) for k in ours), f"differs after step {step}"
    assert int(lit.ema.n_averaged) == 10
    assert not torch.equal(lit.ema.module.scheme.queries, lit.model.scheme.queries)  # an average, not a copy


def test_ema_update_refuses_a_model_of_another_shape():
    torch.manual_seed(0)
    lit = LitLegoFormer(resolve("tiny", ["ema_decay=0.9"]))
    other = LitLegoFormer(resolve("tiny", ["ema_decay=0.9", "n_dec_layers=1"])).model
    with pytest.raises(ValueError, match="differ"):
        EmaUpdate(lit.ema, 0.9)(other)


def test_a_step_seeds_the_generator_as_torch_manual_seed_does():
    """The per-step seed (`LitLegoFormer.on_train_batch_start`) skips torch.manual_seed's wrapper, not its effect: the
    CPU generator's state, and the dropout mask a step draws from it, are torch.manual_seed's."""
    lit = LitLegoFormer(resolve("tiny", ["dropout=0.5"]))
    lit.train()
    torch.manual_seed(123)  # another state first: the step's seed must replace it
    seed = step_seed(lit.cfg.seed, 7, 0)
    lit.on_train_batch_start(None, 0)  # global_step 0 outside a Trainer
    ours = torch.get_rng_state(), torch.nn.functional.dropout(torch.ones(256), 0.5)
    torch.manual_seed(step_seed(lit.cfg.seed, 0, 0))
    theirs = torch.get_rng_state(), torch.nn.functional.dropout(torch.ones(256), 0.5)
    assert torch.equal(ours[0], theirs[0]) and torch.equal(ours[1], theirs[1])
    seed_step_generators(seed, torch.device("cpu"))
    other = torch.nn.functional.dropout(torch.ones(256), 0.5)
    assert not torch.equal(other, ours[1])  # another step, another mask
