"""Self-supervised training of SDMNet (paper section 5.1), resumable bit for bit, on CPU, CUDA or DDP.

A run folder holds ``ckpt.pt`` (model, optimiser, scheduler, iteration, RNG states, resolved config, and with
``train.ema_decay`` > 0 the weight average ``ema`` that validation and inference use; the format of
:mod:`sdmnet.nn.checkpoint`), ``config.json`` (the resolved config, what the perceptual network was, the
precision asked for and used, the pairs used and left out), ``log.jsonl`` (every loss term and the learning rate
of every iteration, and the validation figures every ``val_every`` iterations), ``loss_curve.png`` and
``best.pt`` (the checkpoint of the lowest validation loss so far, in the same format as ``ckpt.pt``; see
:mod:`sdmnet.training.validation`). Under ``torchrun`` every process trains on its own batches and rank 0
writes (:mod:`sdmnet.training.distributed`).

``config.json`` and every checkpoint record what the run trained on: ``training_pairs`` (the pairs that give
gradients) and ``validation_pairs`` (those that choose ``best.pt``), each pair as its name, the split it was read
from (``""``: a folder read whole) and the SHA-256 of its decoded pixels (:mod:`sdmnet.provenance`), and
``dataset_hash`` (:mod:`sdmnet.training.records`). ``sdmnet eval`` and ``compare`` check scored
pairs against them. A resume refuses other pairs (one added, removed, changed or moved) and a checkpoint that
predates these records, with one line.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from phantom.common.config import ConfigError, UserError, first_difference
from phantom.common.files import atomic_write_json, atomic_write_text
from sdmnet.config import RunConfig, to_dict, with_overrides
from sdmnet.data.loader import BatchPlan
from sdmnet.data.memory import BATCH_KEYS, crop_size
from sdmnet.data.pairs import find_pairs
from sdmnet.nn.checkpoint import CHECKPOINT_FORMAT, CheckpointError, read_checkpoint, stored_config, write_checkpoint
from sdmnet.nn.model import SDMNet, prefilter, use_cpu_layout
from sdmnet.nn.precision import native_bfloat16
from sdmnet.nn.vgg import build_perceptual_network
from sdmnet.training.averaging import WeightAverage
from sdmnet.training.curves import draw_loss_curves
from sdmnet.training.distributed import process_device, setup_distributed, wrap_model
from sdmnet.training.loading import check_loader, open_pairs
from sdmnet.training.losses import TERMS, SelfSupervisedLoss
from sdmnet.training.records import check_resume_pairs, check_run_folder, split_records
from sdmnet.training.validation import load_validation, run_validation_split, validate

log = logging.getLogger("veinstereo.sdmnet")

# A resumed run may extend its budget and change how often it writes; everything else must match.
RESUME_MAY_CHANGE = ("iterations", "log_every", "curve_every", "checkpoint_every", "val_every")
# Recompute changes memory and time only (the same gradients), border_fill and view_fusion inference only.
RESUME_MAY_CHANGE_MODEL = ("recompute", "border_fill", "view_fusion")


class TrainingDivergedError(UserError):
    """A loss term became NaN or infinite."""


class Trainer:
    """Trains SDMNet on the image pairs of a dataset; methods are named by stage.

    Args:
        config: the resolved run configuration.
        data_dir: dataset folder, any layout of :mod:`sdmnet.data.pairs` (its ``train`` split, else all of it); may
            be None with ``left`` and ``right``.
        out_dir: run folder for checkpoints, logs and curve.
        device: ``cpu``, ``cuda`` or ``cuda:N`` (under torchrun each process takes ``cuda:LOCAL_RANK``).
        resume: continue from ``out_dir/ckpt.pt``.
        progress: show a tqdm bar (rank 0 only).
        val_dir: a folder of validation pairs (default: the data's ``val`` split, else a held-out share).
        left, right: two image folders matched by file name; ``data_dir`` then only gives calib.txt and disp/.
        skip_bad: leave out unreadable, unmatched or unequal pairs (logged and counted) instead of stopping.
        loader: ``stream`` (read on demand, bounded memory), ``memory`` (every pair decoded once) or ``auto``
            (``memory`` when the pairs' float32 size from the headers is under ``loading.MEMORY_LOADER_BYTES``).
        workers: worker processes of the streaming loader (0 = read in the training process).
        cache_pairs: decoded pairs the streaming loader keeps per process.
    """

    def __init__(
        self,
        config: RunConfig,
        data_dir: str | Path | None,
        out_dir: str | Path,
        device: str = "cpu",
        resume: bool = False,
        progress: bool = True,
        *,
        val_dir: str | Path | None = None,
        left: str | Path | None = None,
        right: str | Path | None = None,
        skip_bad: bool = False,
        loader: str = "auto",
        workers: int = 0,
        cache_pairs: int = 4,
    ) -> None:
        self.config = config
        self.out_dir = Path(out_dir)
        self.ckpt_path = self.out_dir / "ckpt.pt"
        check_run_folder(self.out_dir, resume)
        self.dist = setup_distributed(device)
        self.device = process_device(device, self.dist)
        saved = read_checkpoint(self.ckpt_path) if resume else None  # read once: precision, then the state
        self.config = config = self.fix_precision(config, saved)
        self.progress = progress and self.dist.is_main
        check_loader(loader)
        t = config.train
        found = find_pairs(data_dir, "train", left=left, right=right, skip_bad=skip_bad, labels=False)
        self.skipped = found.skipped
        pairs_root = data_dir if left is None else None  # beside --left/--right: calib.txt, disp/
        self.split = run_validation_split(found, t, pairs_root, val_dir, skip_bad=skip_bad)
        self.provenance = split_records(self.split, pairs_root)
        self.loader, self.data = open_pairs(self.split.train, loader, cache_pairs, workers)
        self.crop = crop_size(self.data.min_shape, t.crop_height, t.crop_width)
        val_h, val_w = t.val_crop_height or t.crop_height, t.val_crop_width or t.crop_width
        self.val_crop = crop_size(self.data.min_shape, val_h, val_w)
        self.val_pairs = load_validation(self.split.val, self.val_crop) if self.dist.is_main else []
        self.best: dict[str, float] | None = None
        self.best_path = self.out_dir / "best.pt"
        self._stream = None
        self._stream_at = -1
        if config.loss.region and config.model.margin_px >= self.crop[1]:
            raise ConfigError(
                f"crop width {self.crop[1]} px leaves nothing after the region margin of "
                f"{config.model.margin_px} px (min_disp + max_disp); use wider images or a smaller max_disp"
            )
        self.iteration = 0
        self.records: list[dict[str, float]] = []
        self.build_model()
        self.build_loss()
        self.build_optimizer()
        if saved is not None:
            self.load_checkpoint(saved)

    # ------------------------------------------------------------------------------------------ setup
    def fix_precision(self, config: RunConfig, saved: dict[str, Any] | None) -> RunConfig:
        """``config`` with ``precision = "auto"`` made concrete: bfloat16 where this device computes it natively.

        A resumed run (``saved``: its checkpoint) keeps the precision it was trained at, whatever this machine
        would choose.
        ``self.precision_note`` says what was asked for, what is used and why (``config.json``).
        """
        requested = config.model.precision
        native, why = native_bfloat16(self.device)
        if requested == "auto":
            if saved is not None:
                used = self.saved_config(saved).model.precision
                why = f"the precision {self.ckpt_path} was trained at"
            else:
                used = "bfloat16" if native else "float32"
            config = with_overrides(config, model={"precision": used})
            if self.dist.is_main:
                log.info("precision auto: %s (%s)", used, why)
        elif requested == "bfloat16" and not native and self.dist.is_main:
            log.warning("precision bfloat16 on %s: %s; precision 'auto' would train in float32", self.device, why)
        self.precision_note = {"requested": requested, "used": config.model.precision, "why": why}
        return config

    def build_model(self) -> None:
        """Seeded weights (identical on every process), then DDP when distributed."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.train.seed)
            self.model = SDMNet(self.config.model)
        self.model.to(self.device)
        if self.device.type == "cpu":
            use_cpu_layout(self.model)
        self.net = wrap_model(self.model, self.device, self.dist)
        decay = self.config.train.ema_decay
        self.average = WeightAverage(self.model, decay) if decay > 0 else None

    @property
    def inference_model(self) -> torch.nn.Module:
        """The network validation scores and inference loads: the weight average when ``ema_decay`` > 0."""
        return self.model if self.average is None else self.average.model

    def build_loss(self) -> None:
        """The loss with its perceptual network (ImageNet, seeded random or none)."""
        cfg = self.config
        vgg, self.perceptual_note = build_perceptual_network(cfg.loss.perceptual, cfg.loss.vgg_path, cfg.train.seed)
        if vgg is not None:
            vgg.to(self.device)
        bf16 = cfg.model.precision == "bfloat16"
        m = cfg.model
        window = (float(m.min_disp), float(m.min_disp + m.max_disp))
        self.loss = SelfSupervisedLoss(cfg.loss, m.margin_px, m.disp_scale_px, vgg, bf16, window)

    def build_optimizer(self) -> None:
        """Adam (beta1, beta2) and the one-step learning-rate drop of section 5.1."""
        t = self.config.train
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=t.lr, betas=(t.beta1, t.beta2))
        self.scheduler = torch.optim.lr_scheduler.MultiStepLR(
            self.optimizer, milestones=[t.lr_drop_at], gamma=t.lr_after_drop / t.lr
        )

    # -------------------------------------------------------------------------------------- iteration
    def batch_plan(self, rank: int | None = None) -> BatchPlan:
        """How the batches of this process (or of ``rank``) are drawn."""
        t, aug = self.config.train, self.config.augment
        rank = self.dist.rank if rank is None else rank
        return BatchPlan(t.seed, t.batch_size, self.crop, rank, aug if aug.enabled else None, t.flip_rows)

    def get_batch(self, iteration: int, rank: int | None = None) -> dict[str, torch.Tensor]:
        """The image-only batch of ``iteration`` for this process (or for ``rank``), on the device.

        Inside :meth:`train` the batches come from the loader's workers, prepared ahead; the same batch is
        computed here directly otherwise.
        """
        if rank is None and self._stream is not None and iteration == self._stream_at:
            batch = next(self._stream)
            self._stream_at += 1
        else:
            batch = self.data.batch(iteration, self.batch_plan(rank))
        if set(batch) != set(BATCH_KEYS):
            raise RuntimeError(f"training batch must hold only {BATCH_KEYS}, got {sorted(batch)}")
        return {key: value.to(self.device) for key, value in batch.items()}

    def process_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Pre-filter, predict both views, and compute every loss term (``'total'`` included)."""
        return self.forward_terms(batch, self.net)[0]

    def forward_terms(self, batch: dict[str, torch.Tensor], net: torch.nn.Module) -> tuple[dict, torch.Tensor]:
        """The loss terms of a batch through ``net`` and the left view's disparity (B, 1, H, W) px."""
        sigma = self.config.model.prefilter_sigma_px
        left, right = prefilter(batch["left"], sigma), prefilter(batch["right"], sigma)
        disp_left, disp_right = net(left, right, both=True)
        return self.loss(left, right, disp_left, disp_right), disp_left

    def run_validation(self) -> dict[str, float]:
        """Validate (rank 0), keep ``best.pt`` when the validation loss is the lowest so far; the figures."""
        if not self.dist.is_main or not self.val_pairs:
            return {}
        figures = validate(self.val_pairs, self.forward_terms, self.inference_model, self.device)
        if self.best is None or figures["val_total"] < self.best["val_total"]:
            self.best = {"iteration": self.iteration, **figures}
            self.save_checkpoint(self.best_path)
        return figures

    def check_finite(self, terms: dict[str, torch.Tensor], iteration: int) -> None:
        """Stop with the iteration and the term when a loss is NaN or infinite."""
        for name in (*TERMS, "total"):
            value = float(terms[name].detach())
            if not math.isfinite(value):
                raise TrainingDivergedError(
                    f"iteration {iteration}: loss term '{name}' is {value}; training stopped "
                    f"(last checkpoint: {self.ckpt_path if self.ckpt_path.exists() else 'none'})"
                )

    def step(self) -> dict[str, float]:
        """One optimisation step; returns the logged values of this iteration."""
        self.net.train()
        lr = self.optimizer.param_groups[0]["lr"]
        terms = self.process_batch(self.get_batch(self.iteration))
        self.check_finite(terms, self.iteration)
        self.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        self.optimizer.step()
        self.scheduler.step()
        if self.average is not None:
            self.average.update(self.model)
        record = {"iteration": self.iteration, "lr": lr}
        record.update({name: float(terms[name].detach()) for name in (*TERMS, "total")})
        self.iteration += 1
        return record

    # ------------------------------------------------------------------------------------ persistence
    def state(self) -> dict[str, Any]:
        """Everything a bit-for-bit resume needs."""
        rng = {"torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state_all()
        return {
            "format": CHECKPOINT_FORMAT,
            "iteration": self.iteration,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": rng,
            "config": to_dict(self.config),
            "perceptual": self.perceptual_note,
            "crop": list(self.crop),
            "world_size": self.dist.world_size,
            "best": self.best,
            "validation": {"source": self.split.source, "pairs": [ref.name for ref in self.split.val]},
            **self.provenance,
            **({} if self.average is None else {"ema": self.average.state_dict()}),
        }

    def save_checkpoint(self, path: Path | None = None) -> Path:
        """Write ``ckpt.pt`` (or ``path``) atomically (rank 0)."""
        path = self.ckpt_path if path is None else path
        if self.dist.is_main:
            write_checkpoint(self.state(), path)
        return path

    def saved_config(self, ckpt: dict[str, Any]) -> RunConfig:
        """The config stored in the run's checkpoint ``ckpt`` (as read from ``ckpt.pt``)."""
        return stored_config(ckpt, str(self.ckpt_path))

    def load_checkpoint(self, ckpt: dict[str, Any]) -> None:
        """Restore model, optimiser, scheduler, iteration and RNG from ``ckpt`` (``ckpt.pt``) of the same config."""
        mine, theirs = to_dict(self.config), to_dict(self.saved_config(ckpt))
        mine_train = {k: v for k, v in mine["train"].items() if k not in RESUME_MAY_CHANGE}
        theirs_train = {k: v for k, v in theirs.get("train", {}).items() if k not in RESUME_MAY_CHANGE}
        mine_model = {k: v for k, v in mine["model"].items() if k not in RESUME_MAY_CHANGE_MODEL}
        theirs_model = {k: v for k, v in theirs.get("model", {}).items() if k not in RESUME_MAY_CHANGE_MODEL}
        diff = first_difference(
            {**mine, "train": mine_train, "model": mine_model}, {**theirs, "train": theirs_train, "model": theirs_model}
        )
        if diff:
            key, a, b = diff
            raise CheckpointError(
                f"{self.ckpt_path}: written with another config, key {key} ({a!r} vs {b!r}); resume needs the same"
            )
        check_resume_pairs(ckpt, self.provenance, self.ckpt_path)
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        if self.average is not None:
            if "ema" not in ckpt:
                raise CheckpointError(f"{self.ckpt_path}: no weight average to resume (train.ema_decay > 0)")
            self.average.load_state_dict(ckpt["ema"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        if "cuda" in ckpt["rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(ckpt["rng"]["cuda"])
        self.iteration = int(ckpt["iteration"])
        self.best = ckpt.get("best")
        log_path = self.out_dir / "log.jsonl"
        if log_path.exists():
            lines = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
            self.records = [r for r in lines if r["iteration"] < self.iteration]
        log.info("resumed %s at iteration %d", self.ckpt_path, self.iteration)

    def write_logs(self, curve: bool) -> None:
        """Rewrite ``log.jsonl`` (and ``loss_curve.png`` when ``curve``) atomically (rank 0)."""
        if not self.dist.is_main:
            return
        text = "".join(json.dumps(r) + "\n" for r in self.records)
        atomic_write_text(self.out_dir / "log.jsonl", text)
        if curve:
            draw_loss_curves(self.records, self.out_dir / "loss_curve.png")

    def write_config(self) -> None:
        """``config.json``: the resolved config, the perceptual network used, device and world size."""
        if self.dist.is_main:
            payload = {
                "config": to_dict(self.config),
                "perceptual": self.perceptual_note,
                "precision": self.precision_note,
                "crop": list(self.crop),
                "val_crop": list(self.val_crop),
                "device": str(self.device),
                "world_size": self.dist.world_size,
                "samples": len(self.data),
                "loader": self.loader,
                "skipped": self.skipped,
                "validation": {"source": self.split.source, "pairs": [ref.name for ref in self.split.val]},
                **self.provenance,
            }
            atomic_write_json(self.out_dir / "config.json", payload)

    # ------------------------------------------------------------------------------------------- loop
    def train(self, stop_at: int | None = None) -> Path:
        """Train to ``config.train.iterations`` (or stop early at ``stop_at``); returns the checkpoint path."""
        t = self.config.train
        end = t.iterations if stop_at is None else min(stop_at, t.iterations)
        self.write_config()
        bar = tqdm(total=t.iterations, initial=self.iteration, disable=not self.progress, desc="sdmnet train")
        start = time.perf_counter()
        self._stream, self._stream_at = self.data.batches(self.iteration, end, self.batch_plan()), self.iteration
        try:
            while self.iteration < end:
                record = self.step()
                record["time_s"] = round(time.perf_counter() - start, 3)
                self.records.append(record)
                bar.update(1)
                bar.set_postfix(loss=f"{record['total']:.4f}", lr=f"{record['lr']:.0e}")
                done = self.iteration
                if t.val_every and (done % t.val_every == 0 or done == t.iterations):
                    record.update(self.run_validation())
                if done % t.checkpoint_every == 0 or done == end:
                    self.save_checkpoint()
                if done % t.log_every == 0 or done % t.checkpoint_every == 0 or done == end:
                    self.write_logs(curve=done % t.curve_every == 0 or done == end)
        finally:
            bar.close()
            self._stream = None  # stops the loader's workers
        return self.ckpt_path
