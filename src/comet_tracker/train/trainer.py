"""``comet-tracker train``: offline training of the COMET head, single process or DDP, resumable.

The recipe is the paper's (Sec. 4.1, docs/design.md §3.5): the frozen ImageNet backbone gives block3/block4
features of a reference and a test crop; only the head is trained, with Adam (lr 1e-4, weight decay
1e-5), a x0.2 step every 15 epochs, 60 epochs of 64,000 pairs in batches of 64, and the multitask
loss ``L_IoU + 4 L_CLE``. Everything is a field of :class:`~comet_tracker.train.config.TrainConfig`.

Run it as ``comet-tracker train --config FILE --output DIR [--data NAME=DIR ...] [--resume]`` or,
for several processes, ``torchrun --nproc_per_node N -m comet_tracker train ...``
(DistributedDataParallel; NCCL on GPUs, gloo on CPUs). ``schedule.batch_size`` is the global batch:
rank ``r`` processes the ``r``-th slice of every global batch, so the sample stream is the same for
any number of processes.

Speed on a CPU. The frozen backbone costs more than the head, so on a CPU it runs inside the
DataLoader workers (``runtime.backbone_in_workers``), on the whole batch of reference and test crops
in one ONNX Runtime call (``runtime.backbone_runtime``; eager PyTorch under ``no_grad`` as the
fallback). The main process then only runs the head's forward and backward while the workers
decode, crop and extract the next batches: on a 2-core machine the two halves overlap. On a GPU the
backbone runs in the main process on the device.

Resuming. A checkpoint (``checkpointing.py``) is written every ``checkpoint.every_iterations`` steps
and at every epoch end. Sample ``i`` of epoch ``e`` is a pure function of ``(seed, e, i)``, so
``--resume`` continues from the newest checkpoint with the same weights, optimizer and scheduler
state and the next sample of the same stream: a killed and resumed run ends with the same weights
as an uninterrupted one (same machine, same number of processes and threads).

Outputs in ``OUT``: ``config.toml`` / ``config.json`` (resolved, with dataset roots),
``checkpoints/``, ``train_log.csv`` (always), ``tensorboard/`` (when tensorboard is installed),
``head.safetensors`` + ``head.json`` (the final head, loadable by ``load_head`` / ``load_tracker``)
and ``summary.json``.

This module is the run itself (``_Run``: setup, the step loop, validation, checkpoints, logs). What
it is built from lives beside it: ``datasets.py`` (the pair samplers from the config's datasets),
``model_setup.py`` (backbone, network, initial head, loss), ``loaders.py`` (DataLoaders and the
feature-pool wiring), ``stopping.py`` (stop signals and the resume tests' fault injection),
``features.py``, ``distributed.py``, ``run_log.py`` and ``checkpointing.py``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import torch
from torch import Tensor, nn

from ..config import differences, save_json, to_dict
from ..files import check_output_dir
from .checkpointing import HEAD_FILE, checkpoint_name, code_version, latest_checkpoint, load_training_state, save_checkpoint
from .config import TrainConfig, check_data_keys, dump_train_toml, load_train_config, parse_data_roots, parse_overrides
from .datasets import DataSetup, build_pair_sampler
from .distributed import DistEnv, all_reduce_sum, barrier, dist_env, init_process_group, training_device
from .features import FeatureCollate, layout, make_feature_fn
from .loaders import LoaderFactory, pool_key, pool_loader
from .loss import iou_stationarity
# re-exported under the names the tests and benchmarks import from here
from .model_setup import build_training_backbone as _build_backbone
from .model_setup import build_training_network as _build_network
from .model_setup import load_initial_head as _load_initial_head
from .model_setup import loss_function
from .model_setup import reference_proposals as _effective_reference_proposals
from .processing import PairDataset, PairProcessor
from .run_log import CsvLog, tensorboard_writer
from .sampler import TRAIN_STREAM, VALIDATION_STREAM, RankBatchSampler
from .stopping import KILL_ENV, FaultInjection, StopRequest, TrainingInterrupted

# KILL_ENV, FeatureCollate and build_pair_sampler are re-exported: tests and benchmarks use them from here
__all__ = ["run_training", "train", "TrainResult", "TrainingInterrupted", "build_pair_sampler", "FeatureCollate", "KILL_ENV"]

log = logging.getLogger("comet_tracker.train")

# Config sections that may change when a run is resumed: they change how, not what, is computed
# (bitwise equality with an uninterrupted run also needs the same thread count and runtime.channels_last).
_RESUMABLE_CHANGES = ("runtime", "logging", "checkpoint", "schedule.epochs", "feature_pool.path")


# --------------------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What a finished run produced."""

    output: Path
    head: Path
    steps: int
    metrics: dict[str, Any]


def _state_digest(tensors: Mapping[str, Tensor]) -> str:
    """sha256 of the tensors' bytes in name order: equal on every rank when the ranks hold equal weights."""
    h = hashlib.sha256()
    for name, t in sorted(tensors.items()):
        h.update(name.encode())
        h.update(t.detach().to("cpu").contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _resumable(path: str) -> bool:
    """Config paths a resumed run may change (dataset roots, and the sections in ``_RESUMABLE_CHANGES``)."""
    return path.rsplit(".", 1)[-1] == "root" or any(path == p or path.startswith(p + ".") for p in _RESUMABLE_CHANGES)


class _Run:
    """State and steps of one training run (one process of it)."""

    def __init__(self, cfg: TrainConfig, output: Path, roots: Mapping[str, Path], resume: bool, device: Optional[str]) -> None:
        self.env = dist_env()
        self.device = training_device(device, self.env)
        init_process_group(self.env, self.device)
        self.cfg = cfg
        self.out = Path(output)
        self._set_threads()
        self.resume_from = self._prepare_output(resume)

        # Models before the (slow) dataset scan, so a config mistake there fails at once.
        self.n_ref = _effective_reference_proposals(cfg)
        self.backbone = _build_backbone(cfg, self.device)
        net = _build_network(cfg, self.n_ref)
        if cfg.model.init_head:
            _load_initial_head(net, cfg.model.init_head)
        net = net.to(self.device)
        cl = cfg.runtime.channels_last
        self.channels_last = cl == "on" or (cl == "auto" and self.device.type == "cpu")
        if self.channels_last:
            net = net.to(memory_format=torch.channels_last)
        self.data: DataSetup = build_pair_sampler(cfg, roots)
        if self.env.distributed and cfg.runtime.sync_batchnorm and self.device.type == "cuda":
            net = nn.SyncBatchNorm.convert_sync_batchnorm(net)
        self.net = net
        self.model: nn.Module = net
        if self.env.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.model = DDP(net, device_ids=ids)
        o = cfg.optimizer
        self.optimizer = torch.optim.Adam(net.parameters(), lr=o.lr, betas=o.betas, weight_decay=o.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, step_size=o.lr_decay_epochs, gamma=o.lr_decay)
        self.loss = loss_function(cfg)
        self.iterations = cfg.schedule.iterations_per_epoch
        self.step = 0
        self.skipped_frames = 0
        self.history: list[dict[str, Any]] = []
        self.last_train: dict[str, float] = {}
        self.last_val: dict[str, float] = {}
        self._val_pairs = 0
        self.faults = FaultInjection.from_env()
        self.stop = StopRequest()
        if self.resume_from is not None:
            self._load(self.resume_from)
        self.start_step = self.step
        self.checkpointed_step = self.step  # a resumed run's step is its checkpoint's (0: nothing to lose)
        self._in_step = False
        self._loaders()
        self.csv: Optional[CsvLog] = None
        self.tb = None

    # ------------------------------------------------------------------ setup
    def _set_threads(self) -> None:
        rt = self.cfg.runtime
        n = rt.num_threads
        if n == 0 and "OMP_NUM_THREADS" not in os.environ:
            cores = max(1, (os.cpu_count() or 1) // max(1, self.env.local_world_size))
            if self.device.type == "cpu" and rt.backbone_in_workers:
                # The workers (one thread each) carry the backbone; leave them their cores.
                cores -= rt.num_workers
            n = max(1, cores)
        if n > 0:
            torch.set_num_threads(n)

    def _prepare_output(self, resume: bool) -> Optional[Path]:
        ckpt = latest_checkpoint(self.out)
        if ckpt is not None and not resume:
            raise ValueError(
                f"--output {self.out}: already holds a training run (checkpoint {ckpt.name}); "
                f"pass --resume to continue it or choose another folder"
            )
        saved = self.out / "config.json"
        if resume and saved.is_file():
            # A section the run's version did not have yet (e.g. feature_pool) had its default then.
            old = {**to_dict(TrainConfig()), **json.loads(saved.read_text())}
            diff = differences(old, to_dict(self.cfg), skip=_resumable)
            if diff:
                raise ValueError(
                    f"--resume: the config differs from the run's {saved} in {', '.join(diff)}; "
                    f"only {', '.join(_RESUMABLE_CHANGES)} may change when resuming"
                )
        if resume and ckpt is None:
            log.info("--resume: no checkpoint in %s yet; starting from scratch", self.out)
        if self.env.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
        return ckpt

    def _resolved_config(self) -> TrainConfig:
        """The config with every dataset's root filled in (what ``config.toml`` holds)."""
        from ..config import replace

        def fill(items):
            out = []
            for ds in items:
                root = self.data.roots.get(ds.data_key)
                out.append(replace(ds, root=root) if root else ds)
            return tuple(out)

        data = replace(self.cfg.data, datasets=fill(self.cfg.data.datasets))
        val = replace(self.cfg.validation, datasets=fill(self.cfg.validation.datasets))
        return replace(self.cfg, data=data, validation=val)

    def _loaders(self) -> None:
        cfg, env = self.cfg, self.env
        rt = cfg.runtime
        in_workers = self.device.type == "cpu" and rt.backbone_in_workers
        size = cfg.processing.output_size
        if in_workers:
            # Export (and cache) the ONNX graph once here, so the workers only load it.
            threads = 1 if rt.num_workers > 0 else torch.get_num_threads()
            if rt.num_workers > 0 and rt.backbone_runtime != "torch":
                make_feature_fn(self.backbone, rt.backbone_runtime, 1, size)
            collate = FeatureCollate(self.backbone, rt.backbone_runtime, threads, size, self.channels_last)
            self.main_features = None
        else:
            collate = FeatureCollate(None)
            self.main_features = make_feature_fn(self.backbone, rt.backbone_runtime, torch.get_num_threads(), size)
        loader = LoaderFactory(rt, cfg.seed * 1000 + env.rank, self.device.type == "cuda", collate)

        train_proc = PairProcessor(cfg.processing, num_reference_proposals=self.n_ref)
        train_ds = PairDataset(self.data.train, train_proc, cfg.seed, TRAIN_STREAM, cfg.data.max_decode_retries)
        self.train_batches = RankBatchSampler(cfg.schedule.batch_size, self.iterations, env.rank, env.world_size)
        pool = cfg.feature_pool.pairs > 0
        self.train_loader = self._pool_loader("train", train_ds, self.train_batches, loader) if pool else loader(train_ds, self.train_batches)
        self.val_loader = None
        if self.data.validation is not None and cfg.validation.samples > 0:
            vb = cfg.validation.batch_size
            if vb % env.world_size:
                raise ValueError(f"validation.batch_size {vb} must be divisible by the number of processes {env.world_size}")
            val_proc = PairProcessor(cfg.processing, num_reference_proposals=self.n_ref, augment=False)
            val_ds = PairDataset(self.data.validation, val_proc, cfg.seed, VALIDATION_STREAM, cfg.data.max_decode_retries, fixed_epoch=0)
            self.val_batches = RankBatchSampler(vb, max(1, cfg.validation.samples // vb), env.rank, env.world_size)
            if pool and cfg.feature_pool.validation:
                self.val_loader = self._pool_loader("validation", val_ds, self.val_batches, loader)
            else:
                self.val_loader = loader(val_ds, self.val_batches)

    def _pool_loader(self, kind: str, dataset: PairDataset, batches: RankBatchSampler, loader: LoaderFactory) -> torch.utils.data.DataLoader:
        """Build (or reuse) the ``kind`` feature pool from ``dataset``'s samples, and a loader over it."""
        return pool_loader(
            kind, dataset, batches, cfg=self.cfg, key=pool_key(kind, self.cfg, self._resolved_config(), self.n_ref),
            output=self.out, env=self.env, loader=loader, features=None if self.main_features is None else self._features,
            n_ref=self.n_ref, channels_last=self.channels_last,
        )  # fmt: skip

    # ------------------------------------------------------------------ checkpoints
    def _state(self, epoch_end: bool) -> dict[str, Any]:
        return {
            "step": self.step,
            "epoch": self.step // self.iterations,
            "epoch_end": epoch_end,
            "iterations_per_epoch": self.iterations,
            "world_size": self.env.world_size,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "sampler": {"seed": self.cfg.seed, "stream": TRAIN_STREAM, "epoch": self.step // self.iterations,
                        "next_iteration": self.step % self.iterations,
                        "next_sample": self.step * self.cfg.schedule.batch_size},
            "skipped_frames": self.skipped_frames,
            "history": json.dumps(self.history),
        }  # fmt: skip

    def _card(self) -> dict[str, Any]:
        version = code_version()
        return {
            "training": {
                "config": to_dict(self._resolved_config()),
                "step": self.step,
                "epoch": self.step / self.iterations,
                "world_size": self.env.world_size,
                "created_by": "comet-tracker train",
            },
            "git_commit": version["git_commit"],
            "git_dirty": version["git_dirty"],
            "data": self.data.description,
            "metrics": {"train": self.last_train, "validation": self.last_val, "skipped_frames": self.skipped_frames},
        }

    def _sync_buffers(self) -> None:
        """Give every rank rank 0's BatchNorm statistics (DDP keeps parameters, not buffers, equal)."""
        if not self.env.distributed:
            return
        import torch.distributed as dist

        for b in self.net.buffers():
            dist.broadcast(b.data, src=0)

    def _checkpoint(self, epoch_end: bool) -> None:
        self.checkpointed_step = self.step
        self._sync_buffers()
        if self.env.is_main:
            every = self.iterations
            keep = (lambda s: s % every == 0) if self.cfg.checkpoint.keep_epochs else None
            save_checkpoint(
                self.out, self.step, self.net, self._card(), self._state(epoch_end),
                keep_last=self.cfg.checkpoint.keep_last, keep=keep,
                before_rename=self.faults.in_checkpoint(self.step),
            )  # fmt: skip
        barrier(self.env)

    def _load(self, folder: Path) -> None:
        from ..models.checkpoint import load_head

        state = load_training_state(folder)
        if state.get("iterations_per_epoch") != self.iterations:
            raise ValueError(
                f"--resume: checkpoint {folder} has {state.get('iterations_per_epoch')} iterations per epoch, "
                f"the config {self.iterations}; schedule.batch_size and samples_per_epoch must not change"
            )
        if state.get("world_size") != self.env.world_size:
            log.warning(
                "--resume: the checkpoint was written by %s process(es), this run has %d; the sample stream is "
                "the same, but per-process BatchNorm batches differ from an uninterrupted run",
                state.get("world_size"), self.env.world_size,
            )  # fmt: skip
        loaded, _card = load_head(folder / HEAD_FILE, device=self.device)
        self.net.load_state_dict(loaded.state_dict())
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        self.step = int(state["step"])
        self.skipped_frames = int(state.get("skipped_frames", 0))
        self.history = json.loads(state.get("history", "[]"))
        if self.env.is_main:
            log.info("resumed from %s (step %d, epoch %.2f)", folder, self.step, self.step / self.iterations)

    # ------------------------------------------------------------------ steps
    def _features(self, batch: dict[str, Any]) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        dev = self.device
        if "ref_feats" in batch:
            ref = {k: v.to(dev, non_blocking=True) for k, v in batch["ref_feats"].items()}
            test = {k: v.to(dev, non_blocking=True) for k, v in batch["test_feats"].items()}
            return ref, test
        assert self.main_features is not None
        n = batch["ref_image"].shape[0]
        images = torch.cat([batch["ref_image"], batch["test_image"]]).to(dev, non_blocking=True)
        feats = self.main_features(images)
        cl = self.channels_last
        return {k: layout(v[:n], cl) for k, v in feats.items()}, {k: layout(v[n:], cl) for k, v in feats.items()}

    def _forward(self, batch: dict[str, Any], module: nn.Module) -> tuple[Tensor, dict[str, Tensor]]:
        dev = self.device
        ref, test = self._features(batch)
        proposals = batch["proposals"].to(dev)
        lam = self.cfg.loss.lambda_stationarity
        if not (lam > 0 and torch.is_grad_enabled()):
            iou, cle = module(ref, test, batch["ref_boxes"].to(dev), proposals)
            return self.loss(iou, cle, batch["iou_target"].to(dev), batch["cle_target"].to(dev))
        # The true box rides along as proposal N (one forward pass), differentiable for the term.
        n = proposals.shape[1]
        gt = batch["test_box"].to(dev)[:, None, :].clone().requires_grad_(True)
        iou, cle = module(ref, test, batch["ref_boxes"].to(dev), torch.cat([proposals, gt], dim=1))
        total, parts = self.loss(iou[..., :n], None if cle is None else cle[..., :n, :], batch["iou_target"].to(dev), batch["cle_target"].to(dev))
        stat = iou_stationarity(iou[:, :1, n], gt)  # group 0: modulation by the reference GT, as in tracking
        return total + lam * stat, {**parts, "stationarity": stat}

    def validate(self) -> dict[str, float]:
        if self.val_loader is None:
            return {}
        self.net.eval()
        sums: dict[str, float] = {}
        count = 0.0
        with torch.no_grad():
            for batch in self.val_loader:
                total, parts = self._forward(batch, self.net)
                n = float(batch["proposals"].shape[0])
                sums["loss"] = sums.get("loss", 0.0) + float(total) * n
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + float(v) * n
                count += n
                self.skipped_frames += int(batch["skipped_frames"].sum())
        self.net.train()
        keys = sorted(sums)
        reduced = all_reduce_sum([sums[k] for k in keys] + [count], self.env, self.device)
        total_count = reduced[-1]
        self._val_pairs = int(total_count)
        return {k: v / max(total_count, 1.0) for k, v in zip(keys, reduced[:-1])}

    def _stop_requested(self) -> bool:
        """Whether any rank got SIGTERM/SIGINT (ranks agree, so all stop after the same step)."""
        local = float(self.stop.signum or 0)
        if self.env.distributed:
            import torch.distributed as dist

            t = torch.tensor([local], dtype=torch.float64, device=self.device)
            dist.all_reduce(t, op=dist.ReduceOp.MAX)
            local = float(t.item())
        self._stop_signal = int(local)
        return local > 0

    def _train_step(self, batch: dict[str, Any]) -> tuple[float, dict[str, float]]:
        """One optimizer step on ``batch``; returns the loss and its parts as floats."""
        total, parts = self._forward(batch, self.model)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.cfg.optimizer.grad_clip_norm > 0:
            nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.optimizer.grad_clip_norm)
        self.optimizer.step()
        self.step += 1
        value = float(total.detach())
        if not math.isfinite(value):
            raise RuntimeError(f"training loss became {value} at step {self.step}; lower optimizer.lr or check the data")
        return value, {k: float(v.detach()) for k, v in parts.items()}

    def _end_of_epoch(self, total_steps: int) -> None:
        """Decay the learning rate, validate when due, and checkpoint (in that order)."""
        self.scheduler.step()
        epoch = self.step // self.iterations
        if epoch % self.cfg.validation.every_epochs == 0 or self.step == total_steps:
            self.last_val = self.validate()
            if self.last_val:
                self._log_row("val", self.last_val, 0.0, self._val_pairs, self._lr())
        self._checkpoint(epoch_end=True)

    def _faults_and_stop(self, checkpointed: bool, bar: Any) -> None:
        """Injected faults (tests), then a requested stop: checkpoint this step and raise."""
        self.faults.after_step(self.step)
        if self._stop_requested():
            if not checkpointed:
                self._checkpoint(epoch_end=False)
            if bar is not None:
                bar.close()
            raise TrainingInterrupted(self._stop_signal, self.step, self.out / "checkpoints" / checkpoint_name(self.step))

    def _lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])

    def run(self) -> TrainResult:
        cfg, env = self.cfg, self.env
        total_steps = cfg.schedule.epochs * self.iterations
        if self.env.is_main:
            save_json(self._resolved_config(), self.out / "config.json")
            (self.out / "config.toml").write_text(dump_train_toml(self._resolved_config()))
            self.tb = tensorboard_writer(self.out, cfg.logging.tensorboard, self.start_step)
            self._log_setup()
        self.net.train()

        if self.step == 0 and cfg.validation.at_start and self.val_loader is not None:
            self.last_val = self.validate()
            self._log_row("val", self.last_val, 0.0, self._val_pairs, self._lr())

        bar = None
        if env.is_main and cfg.logging.progress and self.step < total_steps:
            from tqdm.auto import tqdm

            bar = tqdm(total=total_steps, initial=self.step, desc="train", unit="it", dynamic_ncols=True, file=sys.stderr)

        try:
            self._train_loop(total_steps, bar)
        except (RuntimeError, ConnectionError, EOFError) as exc:
            # a worker killed by the signal shows up as torch's "worker exited", or, when it dies while
            # sending a batch, as a reset connection / closed pipe on the result queue
            if self.stop.signum is None and not self._stop_follows(exc):
                raise
            self._stop_after_dead_workers(bar)
        if bar is not None:
            bar.close()
        return self._finish()

    def _stop_follows(self, exc: BaseException, wait_s: float = 1.0) -> bool:
        """Whether a stop signal arrives within ``wait_s`` after a DataLoader worker died (``exc``).

        A signal to the whole process group can kill a worker and have torch report it (from its
        SIGCHLD handler, which may be running when the worker dies) before this process's own signal
        handler has run: the run would then fail with the worker's error instead of stopping as asked.
        The signal is on its way, and a sleep lets its handler run. Other errors are not waited on."""
        if not (isinstance(exc, (ConnectionError, EOFError)) or "DataLoader worker" in str(exc)):
            return False
        deadline = time.monotonic() + wait_s
        while self.stop.signum is None and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.stop.signum is not None

    def _stop_after_dead_workers(self, bar: Any) -> None:
        """A stop signal that reached the DataLoader workers too (a SIGTERM to the whole process group,
        as job schedulers send) kills them, and torch then raises wherever the main process is. The
        run stops as asked: with a checkpoint of the last finished step when it was between steps
        (single process), else from its last checkpoint, never with a half-done step's weights."""
        log.warning("the DataLoader workers stopped with the signal; stopping after step %d", self.step)
        if not self._in_step and not self.env.distributed and self.checkpointed_step != self.step:
            self._checkpoint(epoch_end=False)
        if bar is not None:
            bar.close()
        step = self.checkpointed_step
        raise TrainingInterrupted(int(self.stop.signum or signal.SIGTERM), step, self.out / "checkpoints" / checkpoint_name(step))

    def _train_loop(self, total_steps: int, bar: Any) -> None:
        cfg = self.cfg
        window = {"loss": 0.0, "n": 0, "pairs": 0, "skipped": 0, "t": time.perf_counter()}
        parts_sum: dict[str, float] = {}
        while self.step < total_steps:
            epoch, start_it = divmod(self.step, self.iterations)
            self.train_batches.set_epoch(epoch, start_it)
            for batch in self.train_loader:
                self._in_step = True
                value, parts = self._train_step(batch)
                self._in_step = False
                window["loss"] += value
                window["n"] += 1
                window["pairs"] += batch["proposals"].shape[0]
                window["skipped"] += int(batch["skipped_frames"].sum())
                for k, v in parts.items():
                    parts_sum[k] = parts_sum.get(k, 0.0) + v

                epoch_end = self.step % self.iterations == 0
                if self.step % cfg.logging.every_iterations == 0 or epoch_end:
                    self._flush_window(window, parts_sum, bar)
                    parts_sum = {}
                if bar is not None:
                    bar.update(1)
                every = cfg.checkpoint.every_iterations
                checkpointed = epoch_end or (every > 0 and self.step % every == 0)
                if epoch_end:
                    self._end_of_epoch(total_steps)
                elif checkpointed:
                    self._checkpoint(epoch_end=False)
                self._faults_and_stop(checkpointed, bar)
                if self.step >= total_steps:
                    break

    # ------------------------------------------------------------------ logging and the end
    def _log_setup(self) -> None:
        d = self.data.description
        for ds in d["train"]:
            log.info("train data %s: %d sequences (%d skipped), p=%.3f", ds["label"], ds["sequences"], ds["skipped_sequences"], ds["probability"])
        for ds in d["validation"]:
            log.info("validation data %s: %d sequences", ds.get("label"), ds.get("sequences", 0))
        log.info(
            "%d epochs x %d iterations, global batch %d on %d process(es), device %s, %d torch threads",
            self.cfg.schedule.epochs, self.iterations, self.cfg.schedule.batch_size, self.env.world_size,
            self.device, torch.get_num_threads(),
        )  # fmt: skip

    def _flush_window(self, window: dict[str, Any], parts_sum: dict[str, float], bar) -> None:
        keys = sorted(parts_sum)
        local = [window["loss"], float(window["n"]), float(window["pairs"]), float(window["skipped"])] + [parts_sum[k] for k in keys]
        red = all_reduce_sum(local, self.env, self.device)
        n_rank_steps = max(red[1], 1.0)  # steps summed over ranks
        elapsed = max(time.perf_counter() - window["t"], 1e-9)
        pairs = int(red[2])
        self.skipped_frames += int(red[3])
        self.last_train = {"loss": red[0] / n_rank_steps, **{k: v / n_rank_steps for k, v in zip(keys, red[4:])}}
        rate = pairs / elapsed
        if self.env.is_main:
            self._log_row("train", self.last_train, rate, pairs, self._lr())
            if bar is not None:
                post = {k: f"{v:.4f}" for k, v in self.last_train.items()}
                post["pairs/s"] = f"{rate:.1f}"
                bar.set_postfix(post, refresh=False)
        window.update(loss=0.0, n=0, pairs=0, skipped=0, t=time.perf_counter())

    def _log_row(self, phase: str, losses: Mapping[str, float], rate: float, pairs: int, lr: float) -> None:
        entry = {"phase": phase, "epoch": round(self.step / self.iterations, 4), "step": self.step, "lr": lr,
                 "pairs": pairs, "pairs_per_s": rate, "skipped_frames": self.skipped_frames, **dict(losses)}  # fmt: skip
        if phase == "val":
            self.history.append({"step": self.step, **dict(losses)})
        if not self.env.is_main:
            return
        if self.csv is None:
            parts = {k for k in losses if k != "loss"} | ({"stationarity"} if self.cfg.loss.lambda_stationarity > 0 else set())
            self.csv = CsvLog(self.out / "train_log.csv", sorted(parts))
            # Rows a killed run logged after its last checkpoint are redone now: drop them.
            self.csv.truncate_after(self.start_step)
        row = {k: v for k, v in entry.items() if k not in losses}
        row["loss"] = losses.get("loss", float("nan"))
        for k, v in losses.items():
            if k != "loss":
                row[f"loss_{k}"] = v
        self.csv.write(row)
        if self.tb is not None:
            for k, v in losses.items():
                self.tb.add_scalar(f"{phase}/{k}", v, self.step)
            if phase == "train":
                self.tb.add_scalar("train/pairs_per_s", rate, self.step)
                self.tb.add_scalar("train/lr", lr, self.step)

    def _finish(self) -> TrainResult:
        from ..models.checkpoint import save_head

        # Parameters must agree across ranks by themselves (DDP averages gradients); BatchNorm
        # statistics are made equal by the broadcast. Both digests are recorded in summary.json.
        param_digest = _state_digest(dict(self.net.named_parameters()))
        self._sync_buffers()
        digest = _state_digest(self.net.state_dict())
        digests, param_digests = [digest], [param_digest]
        if self.env.distributed:
            import torch.distributed as dist

            digests = [None] * self.env.world_size  # type: ignore[list-item]
            param_digests = [None] * self.env.world_size  # type: ignore[list-item]
            dist.all_gather_object(digests, digest)
            dist.all_gather_object(param_digests, param_digest)
        head = self.out / "head.safetensors"
        metrics = {"train": self.last_train, "validation": self.last_val, "skipped_frames": self.skipped_frames,
                   "validation_history": self.history}  # fmt: skip
        if self.env.is_main:
            if len(set(digests)) != 1 or len(set(param_digests)) != 1:
                log.error("ranks finished with different weights: %s", digests)
            save_head(self.net, head, self._card())
            summary = {"steps": self.step, "epochs": self.step / self.iterations, "world_size": self.env.world_size,
                       "rank_state_sha256": digests, "rank_parameter_sha256": param_digests,
                       "head": str(head), **metrics}  # fmt: skip
            save_json(summary, self.out / "summary.json")
            if self.tb is not None:
                self.tb.close()
            log.info("finished: %d steps, head written to %s", self.step, head)
        barrier(self.env)
        return TrainResult(self.out, head, self.step, metrics)

    def close(self) -> None:
        for name in ("train_loader", "val_loader"):
            loader = getattr(self, name, None)
            it = getattr(loader, "_iterator", None)
            if it is not None and hasattr(it, "_shutdown_workers"):
                it._shutdown_workers()


def train(
    cfg: TrainConfig,
    output: str | Path,
    data_roots: Optional[Mapping[str, Path]] = None,
    resume: bool = False,
    device: Optional[str] = None,
) -> TrainResult:
    """Train the head described by ``cfg`` into ``output`` (see the module docstring).

    Returns a :class:`TrainResult`; the torch thread count of the calling process is restored.
    A ``data_roots`` name that no dataset of ``cfg`` reads is a ``ValueError`` listing the names it does.
    """
    check_data_keys(cfg, dict(data_roots or {}))
    threads = torch.get_num_threads()
    try:
        run = _Run(cfg, Path(output), dict(data_roots or {}), resume, device)
        # workers shut down while a stop's SIGCHLD default holds: torch's handler cannot turn the stop into an error
        with run.stop:
            try:
                return run.run()
            finally:
                run.close()
    finally:
        torch.set_num_threads(threads)


def _setup_logging(env: DistEnv) -> None:
    root = logging.getLogger("comet_tracker")
    if not root.handlers:
        handler = logging.StreamHandler(sys.stderr)
        prefix = f"[rank {env.rank}] " if env.distributed else ""
        handler.setFormatter(logging.Formatter(f"%(asctime)s {prefix}%(levelname)s %(message)s", "%H:%M:%S"))
        root.addHandler(handler)
    root.setLevel(logging.INFO if env.is_main else logging.WARNING)


def run_training(
    config: str | Path,
    output: str | Path,
    data: Sequence[str] = (),
    overrides: Sequence[str] = (),
    resume: bool = False,
    device: Optional[str] = None,
) -> int:
    """What ``comet-tracker train`` does: load ``config`` with ``overrides`` (``KEY=VALUE``, TOML values),
    read ``data`` roots (``NAME=DIR``), train into ``output``, and return the exit status.

    Logging goes to stderr (rank 0 at INFO, others WARNING). A SIGTERM/SIGINT stop checkpoints and
    returns ``128 + signal``; under torchrun the process group is destroyed on the way out.
    """
    env = dist_env()
    _setup_logging(env)
    cfg = load_train_config(config, parse_overrides(list(overrides)))
    roots = parse_data_roots(list(data))
    check_output_dir(Path(output))
    try:
        train(cfg, output, roots, resume=bool(resume), device=device)
    except TrainingInterrupted as stop:
        log.warning("%s", stop)
        return 128 + stop.signum
    finally:
        if env.distributed:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()
    return 0
