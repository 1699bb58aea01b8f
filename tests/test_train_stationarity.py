"""The IoU-stationarity term (beyond the paper): its value, that it trains the head, and the trainer's wiring."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from comet_tracker.train.config import load_train_config
from comet_tracker.train.loss import iou_stationarity
from comet_tracker.train.trainer import _build_network, train

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.toml"


def test_the_term_is_the_size_scaled_squared_gradient():
    gt = torch.tensor([[[10.0, 20.0, 4.0, 8.0]], [[0.0, 0.0, 2.0, 2.0]]], requires_grad=True)
    a = torch.tensor([1.0, -2.0, 0.5, 3.0])
    iou = (gt[:, 0, :] * a).sum(-1)[:, None] * torch.tensor([0.5, 1.0, 1.5])  # (B, R) = (2, 3); mean over R: gradient a
    value = iou_stationarity(iou, gt)
    s = torch.tensor([[4.0, 8.0, 4.0, 8.0], [2.0, 2.0, 2.0, 2.0]])
    expected = ((a * s) ** 2).sum(-1).mean()
    assert value.item() == pytest.approx(expected.item())
    peak = -((gt - torch.tensor([10.0, 20.0, 4.0, 8.0])) ** 2).sum((-1, -2))[:, None]
    assert iou_stationarity(peak[:1], gt).item() == pytest.approx(0.0)  # flat at a maximum
    with pytest.raises(ValueError, match="require grad"):
        iou_stationarity(iou, gt.detach())


def test_minimising_the_term_flattens_the_head_at_the_true_box():
    torch.manual_seed(0)
    cfg = load_train_config(SMOKE)
    net = _build_network(cfg, 7)
    net.train()
    ref = {"block3": torch.rand(2, 40, 16, 16), "block4": torch.rand(2, 112, 8, 8)}
    test = {"block3": torch.rand(2, 40, 16, 16), "block4": torch.rand(2, 112, 8, 8)}
    ref_boxes = torch.tensor([[40.0, 40, 30, 30]]).repeat(2, 8, 1)
    others = torch.tensor([[30.0, 36, 40, 28], [50, 44, 20, 30], [42, 38, 30, 34]]).repeat(2, 1, 1)

    def term() -> torch.Tensor:
        gt = torch.tensor([[44.0, 42, 28, 26]]).repeat(2, 1, 1).requires_grad_(True)
        iou, _ = net(ref, test, ref_boxes, torch.cat([others, gt], 1))
        return iou_stationarity(iou[:, :1, -1], gt)

    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    first = term()
    first.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())  # second order reaches the weights
    opt.step()
    for _ in range(15):
        opt.zero_grad()
        term().backward()
        opt.step()
    assert term().item() < 0.5 * first.item()


def test_the_trainer_logs_the_term_and_validation_stays_the_paper_loss(tmp_path):
    over = [("schedule.epochs", 1), ("schedule.samples_per_epoch", 8), ("validation.samples", 8),
            ("runtime.num_workers", 0), ("runtime.backbone_runtime", "torch"), ("checkpoint.every_iterations", 0)]  # fmt: skip
    train(load_train_config(SMOKE, over + [("loss.lambda_stationarity", 1.0)]), tmp_path / "on")
    train(load_train_config(SMOKE, over), tmp_path / "off")
    rows = {name: list(csv.DictReader((tmp_path / name / "train_log.csv").open())) for name in ("on", "off")}
    on_train = [r for r in rows["on"] if r["phase"] == "train"]
    assert on_train and all(float(r["loss_stationarity"]) >= 0 for r in on_train)
    assert all(r["loss"] != "" and float(r["loss"]) >= float(r["loss_iou"]) for r in on_train)
    # validation at the start is the paper's loss on the same weights, with or without the term
    v_on = [r for r in rows["on"] if r["phase"] == "val"][0]
    v_off = [r for r in rows["off"] if r["phase"] == "val"][0]
    assert v_on["step"] == v_off["step"] == "0" and float(v_on["loss"]) == pytest.approx(float(v_off["loss"]), rel=1e-6)
    with pytest.raises(Exception, match="lambda_stationarity"):
        load_train_config(SMOKE, [("loss.lambda_stationarity", -1.0)])
