"""The CPU kernel layer under the network: which oneDNN kernel each convolution runs, and in what memory layout.

PyTorch picks a CPU convolution kernel by rules made for 2D maps, and runs some 3D operations far slower in
channels-last than their 2D counterparts. The modules here keep the parameters, buffers and state-dict keys of
PyTorch's own (``Conv3d``, ``ConvTranspose3d``, ``BatchNorm3d``, ``ReLU``) and only change which kernel runs:
float32 3D convolutions always in oneDNN, 3D batch norm through the 2D channels-last kernels. The fused
operations (:func:`fused_conv`, :func:`residual`, :func:`frozen_conv_relu`, :class:`ConvReLU`) run a
convolution with its residual sum and ReLU as oneDNN post-ops in one call. Wherever an op is missing (another
device, another build, a CPU without bfloat16 kernels, autograd recording where the op has no backward) each
one is PyTorch's plain expression, with the same values.
"""

from __future__ import annotations

import torch
from torch import nn


class BatchNorm3d(nn.BatchNorm3d):
    """``nn.BatchNorm3d`` that normalises a channels-last 3D volume as the 2D channels-last map it also is.

    A (B, C, D, H, W) tensor stored as NDHWC is, without a copy, a (B, C, D * H, W) tensor stored as NHWC; the
    per-channel statistics and the normalisation are the same, and PyTorch's CPU kernels for 2D channels-last
    batch norm are faster than its 3D ones, the backward pass most of all. Same parameters, buffers and
    state-dict keys as ``nn.BatchNorm3d``.

    In training on the CPU the input is first brought into channels-last: PyTorch runs the small transposed
    convolutions of a batch-1 float32 volume outside oneDNN (see :class:`ConvTranspose3d`) and returns them
    NCDHW, and the backward operations that then mix the two layouts (a ReLU's, an addition's) run far slower.
    Without gradients the copy costs more than it saves and is left out.
    """

    def _check_input_dim(self, input: torch.Tensor) -> None:
        if input.dim() not in (4, 5):
            raise ValueError(f"expected 5D input (got {input.dim()}D input)")

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        """(B, C, D, H, W) -> same shape; channels-last in CPU training (see the class docstring)."""
        if input.dim() == 5 and input.is_cpu and torch.is_grad_enabled():
            input = input.contiguous(memory_format=torch.channels_last_3d)
        if input.dim() != 5 or input.is_contiguous() or not input.is_contiguous(memory_format=torch.channels_last_3d):
            return super().forward(input)
        b, c, d, h, w = input.shape
        flat = input.permute(0, 2, 3, 4, 1).reshape(b, d * h, w, c).permute(0, 3, 1, 2)  # a view, NHWC
        out = super().forward(flat)
        return out.permute(0, 2, 3, 1).reshape(b, d, h, w, c).permute(0, 4, 1, 2, 3)


class ReLU(nn.Module):
    """ReLU that works in place only without autograd.

    After :class:`BatchNorm3d` an in-place ReLU modifies a reshaped view, and autograd then copies every
    gradient through it into the default layout before the ReLU's backward, a copy in every training step.
    Out of place costs one transient volume in training and nothing in inference.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Elementwise ``max(x, 0)``."""
        return torch.relu(x) if torch.is_grad_enabled() else torch.relu_(x)


ONEDNN = torch.backends.mkldnn.is_available()


def _has_onednn_op(name: str) -> bool:
    try:
        found = getattr(torch.ops.mkldnn, name).default is not None  # an internal op: look it up once
    except (AttributeError, RuntimeError):
        return False
    return ONEDNN and found


ONEDNN_TRANSPOSE = _has_onednn_op("_convolution_transpose_pointwise")
ONEDNN_POINTWISE = _has_onednn_op("_convolution_pointwise")
ONEDNN_BINARY = ONEDNN_POINTWISE and hasattr(torch.ops.mkldnn._convolution_pointwise, "binary")


def _onednn_runs_bfloat16() -> bool:
    """Whether this CPU runs oneDNN's bfloat16 kernels (AVX-512 or newer). PyTorch's own convolutions check this
    before they call oneDNN; the fused ops, called directly, would fail without them."""
    try:
        return ONEDNN and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


ONEDNN_BF16 = _onednn_runs_bfloat16()


def _recording(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether autograd records an operation on ``x`` and ``weight`` (a convolution's weight, a summand)."""
    return torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad)


def _onednn_float32(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether a 3D convolution of ``x`` should call oneDNN directly: float32 on the CPU, outside autocast."""
    return ONEDNN and x.is_cpu and x.dtype == weight.dtype == torch.float32 and not torch.is_autocast_enabled("cpu")


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that runs float32 on the CPU in oneDNN whatever the tensor's size.

    PyTorch sends a float32 batch-1 convolution to its im2col kernel when ``C * D * H`` of the input is at most
    20480, a rule made for 2D maps. The hourglass's eighth- and sixteenth-resolution stages of a narrow window
    fall under it (14 levels at the paper window: 64 x 7 x 32 = 14336), and im2col is far slower there than
    oneDNN. The backward pass is PyTorch's own (``convolution_backward``
    picks its kernel by the same rule). Same parameters and state-dict keys; under autocast (bfloat16 already
    runs in oneDNN) or off the CPU it is ``nn.Conv3d``.
    """

    def forward(self, input: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, D, H, W) -> (B, out_ch, D', H', W')."""
        if self.padding_mode != "zeros" or isinstance(self.padding, str) or not _onednn_float32(input, self.weight):
            return super().forward(input)
        return torch.mkldnn_convolution(
            input, self.weight, self.bias, self.padding, self.stride, self.dilation, self.groups
        )


class ConvTranspose3d(nn.ConvTranspose3d):
    """``nn.ConvTranspose3d`` with the oneDNN float32 path of :class:`Conv3d`, for inference only.

    oneDNN's transposed convolution is reached through ``torch.ops.mkldnn._convolution_transpose_pointwise``,
    the op PyTorch's own compiler emits for inference; it has no backward, so with autograd recording, or where
    a build lacks the op, this is ``nn.ConvTranspose3d``.
    """

    def forward(self, input: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        """(B, in_ch, d, h, w) -> (B, out_ch, *output_size) (or the size the stride gives)."""
        if (
            _recording(input, self.weight)
            or not ONEDNN_TRANSPOSE
            or self.padding_mode != "zeros"
            or not _onednn_float32(input, self.weight)
        ):
            return super().forward(input, output_size=output_size)
        extra = self._output_padding(
            input, output_size, list(self.stride), list(self.padding), list(self.kernel_size), 3, list(self.dilation)
        )
        return torch.ops.mkldnn._convolution_transpose_pointwise(
            input, self.weight, self.bias, list(self.padding), list(extra), list(self.stride), list(self.dilation),
            self.groups, "none", [], "",
        )  # fmt: skip


def lone_conv(layer: nn.Module) -> nn.Conv2d | nn.Conv3d | None:
    """The convolution ``layer`` is, or that a ``Sequential(conv, Identity, ...)`` (a folded conv-bn) holds, if
    :func:`fused_conv` can run it as one oneDNN call (2D or 3D, zero padding given as numbers); else None."""
    if isinstance(layer, nn.Sequential) and len(layer) and all(isinstance(m, nn.Identity) for m in layer[1:]):
        layer = layer[0]
    fits = isinstance(layer, (nn.Conv2d, nn.Conv3d)) and layer.padding_mode == "zeros"
    return layer if fits and not isinstance(layer.padding, str) else None


def fused_conv(
    conv: nn.Conv2d | nn.Conv3d, x: torch.Tensor, other: torch.Tensor | None = None, relu: bool = False
) -> torch.Tensor:
    """``conv(x)``, plus ``other`` if given, then a ReLU if ``relu``: in CPU inference one oneDNN convolution.

    Without autograd on the CPU the addition and the ReLU are post-ops of the convolution, applied to each output
    tile while it is still in cache instead of in further passes over the whole map
    (``torch.ops.mkldnn._convolution_pointwise`` and its ``binary`` form, the ops PyTorch's own compiler
    emits). In float32 the values are the same; in bfloat16 the sum is rounded once instead of twice. Under
    autocast the inputs are cast as autocast casts them for a convolution. Anywhere else (autograd recording,
    another device, float64, a build or a CPU without the op) it is the same expression in PyTorch's modules.

    Args:
        conv: a convolution that :func:`lone_conv` accepts.
        x: its input.
        other: a tensor of the output's shape, or None.
        relu: apply a ReLU last.
    """
    dtype = _onednn_dtype(x, conv.weight, other is not None)
    if dtype is None:
        out = conv(x)
        out = out if other is None else out + other
        return torch.relu(out) if relu else out
    x, weight, bias, args = _onednn_operands(conv, x, dtype)
    unary = "relu" if relu else None
    if other is None:
        return torch.ops.mkldnn._convolution_pointwise(x, weight, bias, *args, unary or "none", [], "")
    layout = torch.channels_last_3d if x.dim() == 5 else torch.channels_last
    if x.is_contiguous(memory_format=layout):  # the output takes the input's layout; ``other`` must too
        other = other.to(dtype).contiguous(memory_format=layout)
    else:
        other = other.to(dtype).contiguous()
    return torch.ops.mkldnn._convolution_pointwise.binary(x, other, weight, bias, *args, "add", 1.0, unary, [], None)


def _onednn_operands(conv: nn.Conv2d | nn.Conv3d, x: torch.Tensor, dtype: torch.dtype) -> tuple:
    """``x``, weight and bias cast to ``dtype``, and (padding, stride, dilation, groups) as oneDNN's ops take them."""
    bias = None if conv.bias is None else conv.bias.to(dtype)
    args = (list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)
    return x.to(dtype), conv.weight.to(dtype), bias, args


def _onednn_dtype(x: torch.Tensor, weight: torch.Tensor, with_sum: bool) -> torch.dtype | None:
    """The dtype :func:`fused_conv` runs a convolution of ``x`` in, or None where PyTorch's modules must run it
    (autograd recording, not the CPU, a build or CPU without the op, float64)."""
    return None if _recording(x, weight) else _pointwise_dtype(x, weight, with_sum)


def _pointwise_dtype(x: torch.Tensor, weight: torch.Tensor, with_sum: bool) -> torch.dtype | None:
    """:func:`_onednn_dtype` whether or not autograd records."""
    if not ONEDNN_POINTWISE or not x.is_cpu or (with_sum and not ONEDNN_BINARY):
        return None
    dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
    if x.dtype not in (torch.float32, torch.bfloat16) or weight.dtype not in (dtype, torch.float32):
        return None
    return dtype if dtype == torch.float32 or (dtype == torch.bfloat16 and ONEDNN_BF16) else None


class _FrozenConvReLU(torch.autograd.Function):
    """``relu(conv(x))`` with fixed weights: oneDNN's fused op forward, then only the gradient of ``x``."""

    @staticmethod
    def forward(ctx, x, weight, bias, args):
        out = torch.ops.mkldnn._convolution_pointwise(x, weight, bias, *args, "relu", [], "")
        ctx.save_for_backward(x, weight, out)
        ctx.args = args
        return out

    @staticmethod
    def backward(ctx, grad):
        x, weight, out = ctx.saved_tensors
        padding, stride, dilation, groups = ctx.args
        grad = torch.ops.aten.threshold_backward(grad, out, 0)  # what ReLU's own backward computes
        no_padding = [0] * len(stride)
        grad_x = torch.ops.aten.convolution_backward(
            grad, x, weight, None, stride, padding, dilation, False, no_padding, groups, [True, False, False]
        )[0]
        return grad_x, None, None, None


def frozen_conv_relu(conv: nn.Conv2d | nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """``relu(conv(x))`` for a convolution whose weights get no gradient (the perceptual loss's VGG16).

    The ReLU is a post-op of the oneDNN convolution with autograd recording too, which PyTorch's modules do
    not offer: the backward pass applies the ReLU's mask to the incoming gradient and propagates it to ``x``
    alone, as autograd would for frozen weights. So a pass over every feature map goes, and the values and the
    gradient of ``x`` are the modules' (float32 exactly; bfloat16, like autocast, rounds the convolution's
    output once). Where :func:`fused_conv` cannot run (not the CPU, float64, a build without the op), or the
    weights do take a gradient, it is the modules' expression.
    """
    frozen = not conv.weight.requires_grad and (conv.bias is None or not conv.bias.requires_grad)
    if not (frozen and torch.is_grad_enabled() and x.requires_grad):
        return fused_conv(conv, x, relu=True)
    dtype = _pointwise_dtype(x, conv.weight, False) if lone_conv(conv) is conv else None
    if dtype is None:
        return torch.relu(conv(x))
    return _FrozenConvReLU.apply(*_onednn_operands(conv, x, dtype))


def residual(layer: nn.Module, x: torch.Tensor, other: torch.Tensor | None, relu: bool = False) -> torch.Tensor:
    """``layer(x)``, plus ``other`` if given (then a ReLU if ``relu``), fused into ``layer``'s last convolution.

    ``layer`` is a convolution, a folded conv-bn, or a ``Sequential`` that ends in one (see :func:`lone_conv`);
    its other modules run as they are. Where nothing can be fused (an unfolded batch norm last) it is the plain
    expression; :func:`fused_conv` itself falls back where autograd records.
    """
    conv = lone_conv(layer)
    if conv is None and isinstance(layer, nn.Sequential) and len(layer) > 1:
        conv = lone_conv(layer[-1])
        if conv is not None:
            for module in layer[:-1]:
                x = module(x)
    if conv is not None:
        return fused_conv(conv, x, other, relu)
    out = layer(x)
    out = out if other is None else out + other
    return torch.relu(out) if relu else out


def add_(out: torch.Tensor, other: torch.Tensor, relu: bool = False) -> torch.Tensor:
    """``out + other`` (then a ReLU): in place on ``out`` when autograd is not recording, else a new tensor.

    For the sums after a transposed convolution, whose fresh output nothing else holds: in place the sum
    needs no new volume (oneDNN has no addition post-op for transposed convolutions).
    """
    if _recording(out, other):
        out = out + other
        return torch.relu(out) if relu else out
    out = out.add_(other)
    return out.relu_() if relu else out


class ConvReLU(nn.Module):
    """``relu(conv(x))`` as one oneDNN convolution with the ReLU as its post-op, for inference only.

    See :func:`fused_conv`; the ReLU commutes with rounding to bfloat16, so the values are the same. Made by
    :func:`sdmnet.nn.model.fold_batch_norm`.

    Args:
        conv: a convolution that :func:`lone_conv` accepts.
    """

    def __init__(self, conv: nn.Conv2d | nn.Conv3d) -> None:
        super().__init__()
        if lone_conv(conv) is not conv:
            raise ValueError(f"ConvReLU needs a 2D or 3D convolution with zero padding given as numbers, got {conv}")
        self.conv = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Same shapes as ``conv``."""
        return fused_conv(self.conv, x, relu=True)
