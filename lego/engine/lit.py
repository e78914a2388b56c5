"""The one place training code imports Lightning: a LightningModule around the pure-torch model.

`LitLegoFormer` adds what training needs to `lego.model.LegoFormer` and nothing else:
  - Adagrad (or AdamW, `cfg.optimizer`) with a linear warm-up of the learning rate, then constant (§4.1: lr 0.01, 10K steps,
    no decay): lr(step) = cfg.lr * min(1, (step + 1) / cfg.warmup_steps), stepped every optimizer step;
  - the MSE loss on the clipped volume (§3.1), `lego.compute.losses.mse_loss`;
  - IoU at cfg.threshold, logged as `train_iou` / `val_iou` next to `train_loss` / `val_loss` from
    one `_shared_step(batch, mode)`; validation metrics are reduced across ranks (torchmetrics);
  - a stop with a one-line error when the loss is NaN or infinite (`NonFiniteLossError`).
Scheme "naive" is trained with teacher forcing (target = the ground truth) and validated
autoregressively, as §3.2 describes.

The data modules are in `lego.engine.datamodules`, the callbacks and the CSV logger in `lego.engine.callbacks`.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import pytorch_lightning as pl
import torch
from torch.optim.swa_utils import AveragedModel
from torchmetrics import MeanMetric

from lego.base.config import LegoConfig
from lego.compute.losses import NonFiniteLossError, check_finite, clipped_mse_loss, mse_loss
from lego.model import build_model
from lego.model.legoformer import LegoFormer


def lr_factor(step: int, warmup_steps: int, schedule: str = "constant", max_steps: int = -1) -> float:
    """Multiplier of cfg.lr at optimizer step `step` (0-based): linear warm-up, then 1 (the reference code,
    schedule "constant"), or a cosine from 1 at the end of warm-up to 0 at `max_steps` (schedule "cosine")."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if schedule == "constant" or max_steps <= warmup_steps:
        return 1.0
    progress = min(1.0, (step - warmup_steps) / (max_steps - warmup_steps))
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def step_seed(seed: int, step: int, rank: int) -> int:
    """Seed of the model's own randomness (dropout) at one training step of one rank.

    A pure function of (seed, step, rank), so a resumed run draws the same dropout masks as an
    uninterrupted one without storing random-generator states in the checkpoint.
    """
    digest = hashlib.sha256(f"lego-step:{seed}:{step}:{rank}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF


def seed_step_generators(seed: int, device: torch.device) -> None:
    """`torch.manual_seed(seed)` for the generators a training step on `device` draws from: the CPU's, and on a
    CUDA device every CUDA device's; other accelerators through torch.manual_seed itself. The same generator
    states, without torch.manual_seed's torch._dynamo wrapper and its seeding of every backend: 0.13 ms a call
    on an idle core (1 s of a `small` training's 7,500 steps), about 0.8 ms a step under py-spy."""
    if device.type not in ("cpu", "cuda"):
        torch.manual_seed(seed)
        return
    torch.default_generator.manual_seed(seed)
    if device.type == "cuda":
        torch.cuda.manual_seed_all(seed)


def ema_decay_at(decay: float, n_averaged: int) -> float:
    """The decay of the moving average's update after `n_averaged` updates: min(decay, (1 + n) / (10 + n)), the
    usual warm-up (TensorFlow's ExponentialMovingAverage with num_updates), so that a short run is not an
    average dominated by its first steps' weights."""
    return min(decay, (1.0 + n_averaged) / (10.0 + n_averaged))


def ema_update(decay: float):
    """`AveragedModel`'s multi_avg_fn for an exponential moving average, called once per dtype group: floats
    average = d * average + (1 - d) * current with d = `ema_decay_at(decay, n)` (one foreach kernel); integer
    buffers (BatchNorm's num_batches_tracked, a counter) are copied, where torch's get_ema_multi_avg_fn would
    round them."""

    @torch.no_grad()
    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], n_averaged: torch.Tensor) -> None:
        if averaged[0].is_floating_point():
            torch._foreach_lerp_(averaged, current, 1.0 - ema_decay_at(decay, int(n_averaged)))
        else:
            torch._foreach_copy_(averaged, current)

    return update


class EmaUpdate:
    """`averaged.update_parameters(model)` of an `AveragedModel` made with `ema_update(decay)` and use_buffers=True,
    bit for bit, at less cost per step: the tensor pairs are listed once (AveragedModel lists, detaches and groups
    them at every call), the float ones updated by one foreach lerp, the integer buffers copied. Parameters that do
    not train (a frozen stem) are copied at the first update and left alone after it: a lerp between equal values
    returns them unchanged, so skipping it changes nothing."""

    def __init__(self, averaged: AveragedModel, decay: float):
        self.averaged, self.decay = averaged, decay
        self.pairs = None  # (averaged, current) tensor lists, made at the first update (after the model has moved)

    def _pairs(self, model: torch.nn.Module):
        avg_params, params = list(self.averaged.module.parameters()), list(model.parameters())
        avg_buffers, buffers = list(self.averaged.module.buffers()), list(model.buffers())
        if len(avg_params) != len(params) or len(avg_buffers) != len(buffers):
            raise ValueError("EmaUpdate: the model and its average differ in parameters or buffers")
        lerp = [(a, p) for a, p in zip(avg_params, params) if p.requires_grad]
        lerp += [(a, b) for a, b in zip(avg_buffers, buffers) if b.is_floating_point()]
        copy = [(a, b) for a, b in zip(avg_buffers, buffers) if not b.is_floating_point()]
        everything = list(zip(avg_params, params)) + list(zip(avg_buffers, buffers))
        return ([a for a, _ in lerp], [p for _, p in lerp]), ([a for a, _ in copy], [b for _, b in copy]), everything

    @torch.no_grad()
    def __call__(self, model: torch.nn.Module) -> None:
        if self.pairs is None:
            self.pairs = self._pairs(model)
        (avg_lerp, cur_lerp), (avg_copy, cur_copy), everything = self.pairs
        n = int(self.averaged.n_averaged)
        if n == 0:  # the first update copies everything, as AveragedModel does
            for averaged, current in everything:
                averaged.copy_(current)
        else:
            torch._foreach_lerp_(avg_lerp, cur_lerp, 1.0 - ema_decay_at(self.decay, n))
            if avg_copy:
                torch._foreach_copy_(avg_copy, cur_copy)
        self.averaged.n_averaged += 1


class LitLegoFormer(pl.LightningModule):
    """Training wrapper. `config` is a LegoConfig or its `to_dict()`; it is saved as a hyperparameter,
    so a Lightning checkpoint is self-describing (`LitLegoFormer.load_from_checkpoint(path)`)."""

    def __init__(self, config: dict[str, Any] | LegoConfig, preset: str = "custom"):
        super().__init__()
        config_dict = config.to_dict() if isinstance(config, LegoConfig) else dict(config)
        self.save_hyperparameters({"config": config_dict, "preset": preset})
        self.cfg = LegoConfig.from_dict(config_dict, source="LitLegoFormer config")
        self.preset = preset
        self.model = build_model(self.cfg)
        # cfg.ema_decay > 0: an exponential moving average of the weights (float buffers included), updated after
        # every optimizer step; it is what validation sees and what model.pt holds (`delivered_model`). A submodule,
        # so Lightning's checkpoints carry it ("ema.module.*") and --resume continues it.
        self.ema = None
        if self.cfg.ema_decay > 0:
            self.ema = AveragedModel(self.model, multi_avg_fn=ema_update(self.cfg.ema_decay), use_buffers=True)
            self.ema.requires_grad_(False)
            self.update_ema = EmaUpdate(self.ema, self.cfg.ema_decay)  # what ema.update_parameters(model) computes
        self.val_loss = MeanMetric()  # per-sample means, reduced across ranks at epoch end
        self.val_iou = MeanMetric()

    def delivered_model(self) -> LegoFormer:
        """The weights training delivers: the moving average once it has been updated, else the model itself."""
        if self.ema is not None and int(self.ema.n_averaged) > 0:
            return self.ema.module
        return self.model

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        super().optimizer_step(*args, **kwargs)
        if self.ema is not None:  # here, not in on_train_batch_end: ModelCheckpoint saves before that hook runs
            self.update_ema(self.model)

    def forward(self, images: torch.Tensor, target: torch.Tensor | None = None) -> dict:
        """images (b, v, 3, S, S) -> the model's output dict (see LegoFormer)."""
        return self.model(images, target=target)

    # ------------------------------------------------------------------ steps
    def _shared_step(self, batch: dict, mode: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (loss scalar, per-sample squared error (b,) (None in mode "train"), per-sample IoU (b,)) for mode
        "train" or "val"."""
        from lego.compute.metrics import iou

        volume = batch["volume"]  # (b, n, n, n)
        teacher = self.cfg.scheme == "naive" and mode == "train"  # §3.2: teacher forcing only in training
        target = volume if teacher else None
        model = self.model if mode == "train" else self.delivered_model()
        if "features" in batch:  # stem="pretrained": cached stem features (b, v, c, h, w), the frozen stem's output
            tokens = model.embedding.from_features(batch["features"])
        else:
            tokens = model.embed_views(batch["images"])  # images (b, v, 3, S, S)
        out = model.decode(tokens, target=target, for_loss=mode == "train")
        # scheme "lego": the same loss from the unclipped sum, in fewer passes over the grid
        loss = clipped_mse_loss(out["volume_sum"], volume) if "volume_sum" in out else mse_loss(out["volume"], volume)
        if mode == "train" and not self._logging_step():  # the IoU is only needed where it is logged
            return loss, None, None
        # (b, n, n, n) in [0, 1]; a training step's output leaves the clip to here (for_loss)
        pred = out["volume"] if "volume" in out else out["volume_sum"].clamp_max(1.0)
        # (b,), for validation; training logs the batch loss only (a volume-sized op less per step)
        per_sample_mse = ((pred.detach() - volume) ** 2).flatten(1).mean(1) if mode != "train" else None
        per_sample_iou = iou(pred.detach() >= self.cfg.threshold, volume > 0.5).to(pred.dtype)  # (b,)
        return loss, per_sample_mse, per_sample_iou

    def _logging_step(self) -> bool:
        """True at the training steps whose metrics the Trainer writes (every cfg.log_every_steps)."""
        if self._trainer is None:
            return True
        return (self.global_step + 1) % max(1, self.cfg.log_every_steps) == 0

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        seed_step_generators(step_seed(self.cfg.seed, self.global_step, self.global_rank), self.device)

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, _, per_iou = self._shared_step(batch, "train")
        finite = bool(torch.isfinite(loss.detach()))
        if self._trainer is not None:  # all ranks stop together (one all-reduce of a flag under DDP)
            finite_everywhere = self._trainer.strategy.reduce_boolean_decision(finite, all=True)
        else:
            finite_everywhere = finite
        if not finite_everywhere:
            check_finite(loss.detach(), step=self.global_step, batch_idx=batch_idx, epoch=self.current_epoch)
            raise NonFiniteLossError(f"training loss is NaN or infinite on another rank at global step "
                                     f"{self.global_step}, batch {batch_idx} of epoch {self.current_epoch}: stopping the run")
        if per_iou is None:  # not a logging step: nothing to log (Lightning's per-step logging costs as much
            return loss        # as the small models' encoder)
        b = batch["volume"].shape[0]
        self.log("train_loss", loss, on_step=True, on_epoch=False, prog_bar=True, sync_dist=True, batch_size=b)
        self.log("train_iou", per_iou.mean(), on_step=True, on_epoch=False, prog_bar=True, sync_dist=True,
                 batch_size=b)
        self.log("lr", self.optimizers().param_groups[0]["lr"], on_step=True, on_epoch=False, batch_size=b)
        return loss

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        _, per_mse, per_iou = self._shared_step(batch, "val")
        self.val_loss.update(per_mse)
        self.val_iou.update(per_iou)
        # logging the metric objects makes Lightning compute (all-reduce) them once per validation run
        self.log("val_loss", self.val_loss, on_step=False, on_epoch=True, prog_bar=True)
        self.log("val_iou", self.val_iou, on_step=False, on_epoch=True, prog_bar=True)

    # ------------------------------------------------------------------ optimisation
    def configure_optimizers(self):
        params = [p for p in self.model.parameters() if p.requires_grad]  # a frozen VGG16 is left out
        if self.cfg.optimizer == "adagrad":  # the paper (§4.1)
            optimizer = torch.optim.Adagrad(params, lr=self.cfg.lr)
        else:  # "adamw": faster progress in the few hundred steps a CPU sweep can afford
            # fused: one kernel for all parameters (on one CPU core 4 ms a step instead of 9-15 for the
            # small preset's ~1M parameters; benchmarks/bench_train_speed.py)
            fused = all(p.device.type in ("cpu", "cuda") and p.dtype == torch.float32 for p in params)
            optimizer = torch.optim.AdamW(params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay,
                                          fused=fused or None)
        cfg = self.cfg
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda step: lr_factor(step, cfg.warmup_steps, cfg.lr_schedule, cfg.max_steps))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1}}
