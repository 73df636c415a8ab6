"""validate(): the mean loss terms, the pooled MAE over labelled pixels and over labelled vessel pixels, by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from sdmnet.training.validation import ValidationPair, validate

INF = np.inf


class Recorder(nn.Module):
    """A stand-in network that only remembers the modes it was called in."""

    def __init__(self) -> None:
        super().__init__()
        self.modes: list[tuple[bool, bool]] = []


def fake_terms(disps: list[np.ndarray], totals: list[float]):
    """``terms_of`` that returns the i-th known disparity (1, 1, h, w) and loss total on its i-th call."""
    calls = iter(range(len(disps)))

    def terms_of(batch: dict[str, torch.Tensor], net: Recorder):
        i = next(calls)
        net.modes.append((net.training, torch.is_grad_enabled()))
        assert batch["left"].shape == batch["right"].shape == (1, 1, *disps[i].shape)
        return {"total": torch.tensor(totals[i]), "appearance": torch.tensor(2.0 * totals[i])}, torch.from_numpy(
            disps[i]
        )[None, None]

    return terms_of


def two_pairs(vessel_b: np.ndarray | None) -> tuple[list[ValidationPair], list[np.ndarray]]:
    """Two crops of different sizes with some unlabelled (inf, nan) pixels, and the disparities to return."""
    label_a = np.array([[1.0, 2.0, INF], [4.0, np.nan, 6.0]], dtype=np.float32)
    disp_a = np.array([[1.5, 2.0, 9.0], [1.0, 7.0, 6.25]], dtype=np.float32)
    vessel_a = np.array([[True, False, True], [True, True, False]])  # labelled vessel: (0,0), (1,0)
    label_b = np.array([[10.0, INF], [12.0, 13.0], [14.0, 15.0]], dtype=np.float32)
    disp_b = np.array([[11.0, 0.0], [12.0, 10.0], [14.5, 15.0]], dtype=np.float32)
    views_a = np.full((2, 3), 0.25, np.float32), np.full((2, 3), 0.75, np.float32)
    views_b = np.zeros((3, 2), np.float32), np.ones((3, 2), np.float32)
    pairs = [
        ValidationPair("a", *views_a, label_a, vessel_a),
        ValidationPair("b", *views_b, label_b, vessel_b),
    ]
    return pairs, [disp_a, disp_b]


def test_mae_and_vessel_mae_are_pooled_over_labelled_pixels() -> None:
    """val_mae_px pools |d - label| over every finite label, val_vessel_mae_px over the labelled vessel pixels."""
    vessel_b = np.array([[False, True], [True, True], [False, False]])  # labelled vessel: (1,0), (1,1)
    pairs, disps = two_pairs(vessel_b)
    net = Recorder().train()
    record = validate(pairs, fake_terms(disps, [1.0, 3.0]), net, torch.device("cpu"))
    # a: |0.5| + 0 + |-3| + |0.25| over 4 labels; b: 1 + 0 + 3 + 0.5 + 0 over 5 labels
    assert record["val_mae_px"] == pytest.approx((0.5 + 0 + 3 + 0.25 + 1 + 0 + 3 + 0.5 + 0) / 9)
    # a: (0,0) 0.5, (1,0) 3; b: (1,0) 0, (1,1) 3
    assert record["val_vessel_mae_px"] == pytest.approx((0.5 + 3 + 0 + 3) / 4)
    assert record["val_total"] == pytest.approx(2.0) and record["val_appearance"] == pytest.approx(4.0)
    assert set(record) == {"val_total", "val_appearance", "val_mae_px", "val_vessel_mae_px"}
    assert net.modes == [(False, False), (False, False)] and net.training  # eval, no grad; train mode after


def test_pairs_without_vessels_count_for_the_mae_only() -> None:
    """A pair without a vessel map adds to val_mae_px but not to val_vessel_mae_px."""
    pairs, disps = two_pairs(None)
    record = validate(pairs, fake_terms(disps, [1.0, 1.0]), Recorder().eval(), torch.device("cpu"))
    assert record["val_mae_px"] == pytest.approx(8.25 / 9)
    assert record["val_vessel_mae_px"] == pytest.approx((0.5 + 3) / 2)


def test_no_vessel_maps_give_only_the_mae() -> None:
    """With every vessel map None, only val_mae_px is present."""
    pairs, disps = two_pairs(None)
    pairs[0].vessel = None
    net = Recorder().eval()
    record = validate(pairs, fake_terms(disps, [1.0, 1.0]), net, torch.device("cpu"))
    assert record["val_mae_px"] == pytest.approx(8.25 / 9)
    assert "val_vessel_mae_px" not in record
    assert record["val_total"] == pytest.approx(1.0)
    assert not net.training  # the mode it came in


def test_vessels_only_on_unlabelled_pixels_give_no_vessel_mae() -> None:
    """A vessel map whose pixels are all unlabelled gives no val_vessel_mae_px."""
    pairs, disps = two_pairs(np.array([[False, True], [False, False], [False, False]]))  # (0,1) is inf
    pairs[0].vessel = np.array([[False, False, True], [False, True, False]])  # inf and nan
    record = validate(pairs, fake_terms(disps, [1.0, 1.0]), Recorder(), torch.device("cpu"))
    assert "val_vessel_mae_px" not in record
    assert record["val_mae_px"] == pytest.approx(8.25 / 9)


def test_no_labels_give_neither_mae() -> None:
    """With every label None, neither MAE is present, only the loss terms."""
    pairs, disps = two_pairs(np.ones((3, 2), bool))
    for p in pairs:
        p.disp = None
    record = validate(pairs, fake_terms(disps, [1.0, 2.0]), Recorder(), torch.device("cpu"))
    assert set(record) == {"val_total", "val_appearance"}
    assert record["val_total"] == pytest.approx(1.5)


def test_unlabelled_pairs_leave_the_pooled_mae_alone() -> None:
    """A pair without labels adds to the mean loss but not to either MAE."""
    pairs, disps = two_pairs(np.ones((3, 2), bool))
    pairs[1].disp = None
    record = validate(pairs, fake_terms(disps, [1.0, 1.0]), Recorder(), torch.device("cpu"))
    assert record["val_mae_px"] == pytest.approx((0.5 + 0 + 3 + 0.25) / 4)
    assert record["val_vessel_mae_px"] == pytest.approx((0.5 + 3) / 2)


def test_model_mode_is_restored_when_terms_of_fails() -> None:
    """An error inside terms_of still puts the network back into train mode."""
    pairs, _ = two_pairs(None)

    def broken(batch, net):
        raise RuntimeError("boom")

    net = Recorder().train()
    with pytest.raises(RuntimeError, match="boom"):
        validate(pairs, broken, net, torch.device("cpu"))
    assert net.training
