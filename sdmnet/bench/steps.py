"""The steps ``sdmnet bench`` times: each network's training step and inference, built at one shape and precision.

:func:`build_steps` builds SDMNet and the PSMNet reference (:mod:`sdmnet.bench.psmnet`) with seeded weights and
seeded random images, and returns one callable per step, so that the timing (:mod:`sdmnet.bench.timing`) runs
the same work for both networks:

* A training step of SDMNet is the full step of ``sdmnet train``: both views through the network, every loss
  term (the perceptual one on a seeded random VGG16, which costs what ImageNet weights cost, or none), backward
  and Adam. PSMNet's is its supervised step: one view, three outputs, weighted smooth-L1 against a label,
  backward and Adam. Beside them, SDMNet's 2D features of every image its step encodes (forward and backward)
  and its perceptual term alone (VGG16 over both views' images and reconstructions, forward and backward): the
  part of its step the paper's loss adds and PSMNet has no counterpart of.
* Inference is one left-view disparity of each, under ``torch.inference_mode``, with batch norms folded as
  ``sdmnet predict`` and ``sdmnet eval`` load a checkpoint; beside them SDMNet's 2D features of the two images
  alone, the part both networks run alike, so PSMNet's time over it bounds what any narrower window can gain.

torch is imported inside :func:`build_steps`, so the command line starts without it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

NETWORKS = ("sdmnet", "psmnet")


def build_steps(
    preset: str,
    mode: str,
    precision: str,
    shape: tuple[int, int],
    perceptual: str,
    recompute: str,
    psmnet_max_disp: int,
    mirror: str = "preset",
    device: str = "cpu",
) -> tuple[dict[str, Callable[[], None]], dict[str, Any]]:
    """The two networks' step functions (``{'sdmnet': f, 'psmnet': g}``) and what they are.

    Args:
        preset: SDMNet preset (name or TOML path); its window, backbone and precision scheme are used.
        mode: ``train`` or ``infer``.
        precision: ``float32`` or ``bfloat16`` (both networks).
        shape: (H, W) of the images, batch 1.
        perceptual: ``random`` or ``off`` (SDMNet's perceptual term).
        recompute: SDMNet's activation checkpointing, or ``preset``.
        psmnet_max_disp: PSMNet's D (0: the preset rig's ``ndisp``, else the top of SDMNet's window).
        mirror: how SDMNet's training step matches the right view (``images``, ``features``), or ``preset``.
        device: torch device of both networks and the images (``cpu``, ``cuda``, ``cuda:N``).
    """
    import torch

    from sdmnet.bench.psmnet import PSMNetReference, psmnet_loss
    from sdmnet.config import load_run_config, with_overrides
    from sdmnet.nn.model import SDMNet, count_parameters, fold_batch_norm, pad_to_multiple, use_cpu_layout
    from sdmnet.nn.precision import exact_float32
    from sdmnet.nn.vgg import build_perceptual_network
    from sdmnet.training.losses import SelfSupervisedLoss

    cfg = load_run_config(preset)
    recompute = cfg.model.recompute if recompute == "preset" else recompute
    mirror = cfg.model.mirror if mirror == "preset" else mirror
    cfg = with_overrides(cfg, model={"precision": precision, "recompute": recompute, "mirror": mirror})
    m = cfg.model
    if psmnet_max_disp <= 0:
        psmnet_max_disp = reference_max_disp(m.rig, m.margin_px)
    h, w = shape
    dev = torch.device(device)
    on_cpu = dev.type == "cpu"
    exact_float32(dev)  # both networks: float32 rows are IEEE float32 on a GPU too
    torch.manual_seed(0)
    sdm = SDMNet(m).to(dev)
    psm = PSMNetReference(m, psmnet_max_disp).to(dev)
    for net in (sdm, psm):
        if on_cpu:  # oneDNN's layout; CUDA takes the default one, as sdmnet train does
            use_cpu_layout(net)
    gen = torch.Generator().manual_seed(0)  # drawn on the CPU: the same images on every device
    left, right = torch.rand(1, 1, h, w, generator=gen), torch.rand(1, 1, h, w, generator=gen)
    label = m.min_disp + m.max_disp * torch.rand(1, 1, h, w, generator=gen)
    left, right, label = left.to(dev), right.to(dev), label.to(dev)
    steps: dict[str, Callable[[], None]] = {}
    extra: dict[str, Any] = {}  # what only one mode has
    if mode == "train":
        vgg, _ = build_perceptual_network(perceptual, seed=0)
        window = (float(m.min_disp), float(m.min_disp + m.max_disp))  # as sdmnet train builds its loss
        loss = SelfSupervisedLoss(cfg.loss, m.margin_px, m.disp_scale_px, vgg, precision == "bfloat16", window)
        loss = loss.to(dev)
        opt_s = torch.optim.Adam(sdm.parameters(), lr=1e-3)
        opt_p = torch.optim.Adam(psm.parameters(), lr=1e-3)
        sdm.train()
        psm.train()

        def sdm_step() -> None:
            disp_l, disp_r = sdm(left, right, both=True)
            total = loss(left, right, disp_l, disp_r)["total"]
            opt_s.zero_grad(set_to_none=True)
            total.backward()
            opt_s.step()

        def psm_step() -> None:
            total = psmnet_loss(psm(left, right), label, psmnet_max_disp)
            opt_p.zero_grad(set_to_none=True)
            total.backward()
            opt_p.step()

        steps = {"sdmnet": sdm_step, "psmnet": psm_step}
        encoded = sdm.encoded_images(left, right)
        weights = [p for p in sdm.features.parameters() if p.requires_grad]

        def features_train() -> None:  # the 2D features of every image SDMNet's step encodes, forward and backward
            torch.autograd.grad(sdm.features_of(encoded).float().sum(), weights)

        steps["features_train"] = features_train
        extra = {"encoded_images": int(encoded.shape[0])}
        if loss.perceptual_network is not None and cfg.loss.w_p > 0:
            from sdmnet.nn.warp import warp_left_to_right, warp_right_to_left

            with torch.no_grad():  # reconstructions from the network's own disparities, as in its step
                disp_l, disp_r = sdm(left, right, both=True)
                recon = (warp_right_to_left(right, disp_l), warp_left_to_right(left, disp_r))
            masks = loss.masks(left, right, disp_l, disp_r)

            def perceptual_alone() -> None:  # the paper's perceptual term of SDMNet's step, forward and backward
                recon_l, recon_r = (r.clone().requires_grad_() for r in recon)
                loss.perceptual_term(left, right, recon_l, recon_r, *masks).backward()

            steps["perceptual_term"] = perceptual_alone
    elif mode == "infer":
        for net in (sdm, psm):  # as sdmnet predict and eval load a checkpoint: batch norms folded
            fold_batch_norm(net)
            if on_cpu:
                use_cpu_layout(net)

        def infer(net: torch.nn.Module) -> Callable[[], None]:
            def run() -> None:
                with torch.inference_mode():
                    net(left, right)

            return run

        def features_alone() -> None:  # the part both networks share: the 2D features of both images
            pair = pad_to_multiple(torch.cat([left, right], dim=0))
            with torch.inference_mode():
                sdm.features_of(pair)

        steps = {"sdmnet": infer(sdm), "psmnet": infer(psm), "features": features_alone}
    else:
        raise ValueError(f"mode {mode!r}: allowed 'train', 'infer'")
    info = {
        "preset": str(preset),
        "mode": mode,
        "precision": precision,
        "shape": [1, 1, h, w],
        "sdmnet_window": [m.min_disp, m.min_disp + m.max_disp],
        "recompute": recompute if mode == "train" else "-",
        "mirror": mirror if mode == "train" else "-",
        "perceptual": perceptual if mode == "train" else "-",
        "psmnet_window": [0, psmnet_max_disp],
        "params": {"sdmnet": count_parameters(sdm), "psmnet": count_parameters(psm)},
        "threads": torch.get_num_threads(),
        "device": str(dev),
        "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
        **extra,
    }
    return steps, info


def reference_max_disp(rig: str, window_top: int) -> int:
    """PSMNet's D: the rig's own search range ``ndisp`` (rounded up to 4), else the top of SDMNet's window."""
    if rig:
        from render.rig import load_rig

        ndisp = load_rig(rig).ndisp
    else:
        ndisp = window_top
    return max(4, 4 * -(-ndisp // 4))
