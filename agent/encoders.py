"""Image encoders for the kitchen agent (uint8 RGB 84x84 -> feature vector).

Two conv stacks are offered, both ending in a 7x7 map for an 84x84 input:

* ``"nature"``: the Nature-DQN stack (32 8x8/4, 64 4x4/2, 64 3x3/1) followed by
  Linear -> ``features`` (512 in the paper) + ReLU. With 512 features it has
  about 1.68M parameters, the size quoted in the paper.
* ``"small"``: a CPU-friendly stack of the same shape with 16/32/32 channels
  (about 3x fewer multiply-adds), followed by Linear -> ``features`` + ReLU.

Images are converted to float in [0, 1] and fed in channels_last (NHWC)
memory layout, which is what a permuted (B, H, W, 3) tensor already is, so the
conversion costs no copy; conv weights are kept channels_last as well.

The first convolution (8x8, stride 4) runs *folded* along the width: the frame's
(B, 84, 84, 3) bytes are read, without a copy, as a (B, 84, 21, 12) image whose 12
channels are 4 neighbouring pixels' RGB, and the 8x8 kernel is rearranged into an
8x2 one over those 12 channels with stride (4, 1). It is the same convolution (each
output sums the same products), the parameters keep the usual (32, 3, 8, 8) shape,
and a strided 3-channel convolution, the slowest layer of the stack, becomes a
denser 12-channel one (the README's "Measured training speed" has what it gains;
``scripts/bench_update.py --rows cnn`` times it on and off). Set an encoder's
``fold`` to 1 to run it plainly.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["ENCODERS", "ConvEncoder", "build_encoder"]

# name -> ((out_channels, kernel, stride), ...)
_STACKS = {
    "nature": ((32, 8, 4), (64, 4, 2), (64, 3, 1)),
    "small": ((16, 8, 4), (32, 4, 2), (32, 3, 1)),
}
ENCODERS = tuple(_STACKS)

IMAGE_SIZE = 84


def _out_size(size: int, stack) -> int:
    for _, k, s in stack:
        size = (size - k) // s + 1
    return size


_CONV_RELU: dict = {}  # dtype -> op or None, probed once per dtype


def _conv_relu_op(dtype: torch.dtype = torch.float32):
    """oneDNN's convolution with the ReLU applied inside it (``torch.ops.mkldnn._convolution_pointwise``,
    the op torch's compiler emits for CPU inference) for tensors of ``dtype``, or None where this
    torch build lacks it, refuses that dtype on this CPU, or disagrees with conv2d + relu on a
    probe. oneDNN runs it in bfloat16 only on CPUs with AVX-512 BW/VL/DQ or AVX-NE-CONVERT (an
    AVX2-only CPU raises ``mkldnn_convolution: bf16 path needs the cpu support ...``), where plain
    conv2d still runs. Only for passes without autograd: it has no backward."""
    if dtype not in _CONV_RELU:
        op = None
        try:
            cand = torch.ops.mkldnn._convolution_pointwise
            g = torch.Generator().manual_seed(0)
            x = torch.rand(2, 12, 16, 8, generator=g).to(dtype).contiguous(memory_format=torch.channels_last)
            w = torch.randn(4, 12, 4, 2, generator=g).to(dtype).contiguous(memory_format=torch.channels_last)
            b = torch.randn(4, generator=g).to(dtype)
            want = torch.relu(F.conv2d(x.float(), w.float(), b.float(), (2, 1)))
            with torch.no_grad():
                got = cand(x, w, b, [0, 0], [2, 1], [1, 1], 1, "relu", [], "")
            tol = (1e-4, 1e-5) if dtype == torch.float32 else (3e-2, 3e-2)
            op = cand if got.shape == want.shape and got.dtype == dtype and torch.allclose(
                got.float(), want, rtol=tol[0], atol=tol[1]) else None
        except (AttributeError, RuntimeError, TypeError):
            op = None
        _CONV_RELU[dtype] = op
    return _CONV_RELU[dtype]


class ConvEncoder(nn.Module):
    """f_CNN: e_obs = ReLU(Linear(flatten(conv(obs)))), obs uint8 (B, 84, 84, 3).

    ``fold`` (the first conv's width fold, module docstring) and ``fuse_relu`` (passes without
    autograd on a CPU run each conv with its ReLU as one oneDNN op, where torch offers it) are
    plain attributes; set them to 1 / False to run the stack as written (``bench_update.py``), before
    any low-precision weights are cast (``lowp_weights`` folds the first one)."""

    fuse_relu = True

    def __init__(self, stack, features: int, in_channels: int = 3, image_size: int = IMAGE_SIZE):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for out_c, k, s in stack:
            layers += [nn.Conv2d(c, out_c, kernel_size=k, stride=s), nn.ReLU(inplace=True)]
            c = out_c
        self.conv = nn.Sequential(*layers)
        self.out_channels = c
        self.map_size = _out_size(image_size, stack)
        self.flat_dim = c * self.map_size * self.map_size
        self.fc = nn.Linear(self.flat_dim, features)
        self.features = features
        self.conv.to(memory_format=torch.channels_last)
        first = stack[0]
        # width fold of the first conv: its stride, where the kernel and the image tile by it
        self.fold = first[2] if first[2] > 1 and first[1] % first[2] == 0 and image_size % first[2] == 0 else 1

    # The first conv, folded along the width by ``fold`` (module docstring).
    def fold_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, H, W, C) frames (any dtype) -> the first conv's input (B, fold * C, H, W / fold),
        channels_last: a view of contiguous frames, no copy. Channel ``dx * C + c`` of column
        ``j`` is channel c of pixel column ``fold * j + dx``."""
        b, h, w, c = frames.shape
        return frames.reshape(b, h, w // self.fold, self.fold * c).permute(0, 3, 1, 2)

    def fold_weight(self, weight: torch.Tensor) -> torch.Tensor:
        """The first conv's (O, C, kh, kw) weight as the folded conv's (O, fold * C, kh, kw / fold)
        (differentiable; channels_last): input channel ``dx * C + c``, kernel column kj hold the
        weight of channel c at kernel column ``fold * kj + dx``."""
        o, c, kh, kw = weight.shape
        f = self.fold
        return (weight.reshape(o, c, kh, kw // f, f).permute(0, 4, 1, 2, 3).reshape(o, f * c, kh, kw // f)
                .contiguous(memory_format=torch.channels_last))

    def _convs(self) -> list[nn.Conv2d]:
        return [m for m in self.conv if isinstance(m, nn.Conv2d)]

    def _conv_params(self, first_scale: float | None = None) -> list[torch.Tensor]:
        """(weight, bias) of every conv, in order, the first weight times ``first_scale`` (if
        given) and folded where ``fold > 1``: what ``_run_convs`` reads."""
        params = [t for m in self._convs() for t in (m.weight, m.bias)]
        if first_scale is not None:
            params[0] = params[0] * first_scale
        if self.fold > 1:
            params[0] = self.fold_weight(params[0])
        return params

    def _first_input(self, rgb: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> the first conv's input layout (a view): folded, or (B, 3, H, W)."""
        return self.fold_frames(rgb) if self.fold > 1 else rgb.permute(0, 3, 1, 2)

    def _run_convs(self, x: torch.Tensor, params: list[torch.Tensor]) -> torch.Tensor:
        """The conv stack on ``preprocess``/``lowp_input`` output, with ``params`` = (weight, bias)
        per conv, the first weight already folded (``fold_weight``) where ``fold > 1``."""
        fused = self.fuse_relu and x.device.type == "cpu" and not (
            torch.is_grad_enabled() and (x.requires_grad or any(t.requires_grad for t in params)))
        op = _conv_relu_op(x.dtype) if fused else None
        for i, conv in enumerate(self._convs()):
            stride = (conv.stride[0], 1) if i == 0 and self.fold > 1 else conv.stride
            if op is not None:  # no autograd: oneDNN applies the ReLU inside the convolution
                x = op(x, params[2 * i], params[2 * i + 1], [0, 0], list(stride), [1, 1], 1, "relu", [], "")
            else:
                x = torch.relu_(F.conv2d(x, params[2 * i], params[2 * i + 1], stride))
        return x

    def preprocess(self, rgb: torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> float in [0, 1], channels_last: the first conv's input, (B, 3, H, W),
        or folded (``fold_frames``) where ``fold > 1``."""
        x = self._first_input(rgb).to(torch.float32).mul_(1.0 / 255.0)
        return x.contiguous(memory_format=torch.channels_last)

    def conv_map(self, rgb: torch.Tensor) -> torch.Tensor:
        """Last conv feature map (B, C, h, w) after ReLU."""
        return self._run_convs(self.preprocess(rgb), self._conv_params())

    def project(self, fmap: torch.Tensor) -> torch.Tensor:
        """Feature map (B, C, h, w) -> e_obs (B, features).

        The map is flattened in (h, w, C) order, which is a free view of a
        channels_last tensor; the order is only a fixed permutation of the
        Linear layer's inputs.
        """
        flat = fmap.permute(0, 2, 3, 1).reshape(fmap.shape[0], -1)
        return torch.relu(self.fc(flat))

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.project(self.conv_map(rgb))

    # Low precision (the learner's bfloat16 updates). The weights are cast once per update, or
    # once per target-net copy, and handed in, which is what autocast would do on every call.
    def lowp_weights(self, dtype: torch.dtype = torch.bfloat16) -> list[torch.Tensor]:
        """The conv and projection weights and biases cast to ``dtype`` (differentiable casts;
        channels_last kept), in the order ``conv_map_lowp`` and ``forward_lowp`` read them. The
        first conv's weight carries the 1/255 of ``preprocess``, so the pixels enter as they are
        (``lowp_input``: integers to 255 are exact in bfloat16)."""
        params = self._conv_params(first_scale=1.0 / 255.0)
        return [t.to(dtype) for t in params + [self.fc.weight, self.fc.bias]]

    def lowp_input(self, rgb: torch.Tensor, dtype: torch.dtype = torch.bfloat16) -> torch.Tensor:
        """uint8 (B, H, W, 3) -> the first conv's input (as ``preprocess``) in ``dtype``,
        channels_last, unscaled (0..255): the input of ``conv_map_lowp``, which passes already
        converted frames through, so that two networks reading the same frames convert them once."""
        return self._first_input(rgb).to(dtype).contiguous(memory_format=torch.channels_last)

    def conv_map_lowp(self, rgb: torch.Tensor, weights: list[torch.Tensor]) -> torch.Tensor:
        """``conv_map`` computed in the dtype of ``weights`` (from ``lowp_weights``); the map keeps
        it. ``rgb``: uint8 frames, or ``lowp_input`` of them in that dtype."""
        x = self.lowp_input(rgb, weights[0].dtype) if rgb.dtype == torch.uint8 else rgb
        return self._run_convs(x, weights)

    def forward_lowp(self, rgb: torch.Tensor, weights: list[torch.Tensor]) -> torch.Tensor:
        """``forward`` computed in the dtype of ``weights``; e_obs is handed back as float32."""
        fmap = self.conv_map_lowp(rgb, weights)
        flat = fmap.permute(0, 2, 3, 1).reshape(fmap.shape[0], -1)
        return torch.relu(F.linear(flat, weights[-2], weights[-1])).float()


def build_encoder(name: str, features: int) -> ConvEncoder:
    if name not in _STACKS:
        raise ValueError(f"unknown encoder {name!r}; valid: {', '.join(ENCODERS)}")
    return ConvEncoder(_STACKS[name], features)
