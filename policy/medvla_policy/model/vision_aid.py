"""Help for a from-scratch vision tower: two stems and an auxiliary regression loss.

A Qwen2.5-VL trained from random weights reads global brightness quickly but not blur or a
needle offset of a few pixels (``--observation vision``, where exposure, focus and the
needle-hole error must be read from the two views). The aids, all off by default:

* **a convolutional stem** (``vision_stem="conv"``): each patch goes through three 3 × 3
  convolutions (stride 1, 2, 2) beside the stock linear patch embedding, whose outputs are
  summed (:class:`ConvPatchEmbed`), so the tower starts from local edge and blur detectors
  instead of one linear map per patch;
* **a fixed high-pass stem** (``vision_stem="highpass"``): beside the stock linear patch
  embedding, each patch's grey level goes through fixed (not learned) filters, horizontal and
  vertical differences and a Laplacian, whose magnitudes are divided by the patch's mean
  brightness (:class:`HighpassPatchEmbed`); per-patch statistics of those maps (the maximum,
  the mean of the top decile, the mean, in log scale) and the patch's brightness enter the
  embedding through a small learned map, so edge sharpness (defocus blur) is a first-order
  feature of every token;
* **an auxiliary regression head** (``aux_weight > 0``): the vision tower's merged tokens of
  both views predict the image-derived variables the row's ``state`` holds (the values the
  views were rendered from), and ``aux_weight`` × their masked mean squared error is added to
  the language loss (:func:`aux_targets` builds the targets).

Both live in :class:`MedvlaQwen2_5_VLForConditionalGeneration` (``model_type``
``medvla_qwen2_5_vl``; its config :class:`MedvlaQwen2_5_VLConfig` is Qwen2.5-VL's plus the aid
settings), registered with ``AutoConfig`` and ``AutoModelForImageTextToText`` when this module
is imported, so a saved folder loads offline with ``from_pretrained`` (no remote code). The
Hugging Face proposer and ``train --pretrained`` import it before loading. At serving time the
head is unused: generation is Qwen2.5-VL's.

The targets (:func:`aux_targets`): every image variable of the task (the spec's
``task.image_variables``); a variable in micrometres is mapped to ``sign(v) · log(1 + |v| / 5 µm)``
(fine near zero, where the alignment window is, coarse far out), others are taken as they
are; each is then standardised with the training split's mean and deviation (stored in the
config). Where the camera is down the views are black: those targets are masked out.

This module imports torch and transformers at import time; import it lazily.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, Final

import torch
from torch import nn
from transformers import (
    AutoConfig,
    AutoModelForImageTextToText,
    Qwen2_5_VLConfig,
    Qwen2_5_VLForConditionalGeneration,
)
from transformers.utils.generic import ModelOutput

__all__ = [
    "MODEL_TYPE",
    "STEMS",
    "AuxHead",
    "ConvPatchEmbed",
    "HighpassPatchEmbed",
    "MedvlaQwen2_5_VLConfig",
    "MedvlaQwen2_5_VLForConditionalGeneration",
    "aux_target_names",
    "aux_targets",
    "highpass_filters",
    "register",
]

#: ``model_type`` of a Qwen2.5-VL with the aids.
MODEL_TYPE: Final = "medvla_qwen2_5_vl"
#: The stems ``--vision-stem`` takes.
STEMS: Final = ("patch", "conv", "highpass")
#: The processor's default pixel normalisation (Qwen2.5-VL's, the CLIP constants).
PIXEL_MEAN: Final = (0.48145466, 0.4578275, 0.40821073)
PIXEL_STD: Final = (0.26862954, 0.26130258, 0.27577711)
#: Scale of the signed log map of micrometre variables (near the task's alignment windows).
UM_SCALE: Final = 5.0


class MedvlaQwen2_5_VLConfig(Qwen2_5_VLConfig):  # type: ignore[misc, no-untyped-call, unused-ignore]
    """Qwen2.5-VL's config plus the vision aids.

    Attributes (besides Qwen2.5-VL's):
        vision_stem: ``patch`` (stock), ``conv`` or ``highpass``.
        stem_channels: Channels of the first stem convolution (then 2× and 4×); the hidden
            width of the high-pass stem's map is ``4 ×`` this.
        pixel_mean: The processor's per-channel normalisation mean (the high-pass stem undoes
            it to see brightness).
        pixel_std: The processor's per-channel normalisation deviation.
        aux_names: The image variables the auxiliary head predicts (empty: no head).
        aux_mean: Their training mean (after the µm map), to standardise targets.
        aux_std: Their training deviation.
        aux_tokens: Merged vision tokens per view (the head reads them in order).
        aux_views: Views per sample.
        aux_weight: Weight of the auxiliary loss beside the language loss.
    """

    model_type = MODEL_TYPE

    def __init__(
        self,
        vision_stem: str = "patch",
        stem_channels: int = 16,
        pixel_mean: Sequence[float] = PIXEL_MEAN,
        pixel_std: Sequence[float] = PIXEL_STD,
        aux_names: Sequence[str] = (),
        aux_mean: Sequence[float] = (),
        aux_std: Sequence[float] = (),
        aux_tokens: int = 0,
        aux_views: int = 2,
        aux_weight: float = 0.0,
        **kwargs: Any,
    ) -> None:
        if vision_stem not in STEMS:
            raise ValueError(f"vision_stem must be one of {', '.join(STEMS)}, not {vision_stem!r}")
        super().__init__(**kwargs)
        self.vision_stem = vision_stem
        self.stem_channels = int(stem_channels)
        self.pixel_mean = [float(v) for v in pixel_mean]
        self.pixel_std = [float(v) for v in pixel_std]
        self.aux_names = list(aux_names)
        self.aux_mean = [float(v) for v in aux_mean]
        self.aux_std = [float(v) for v in aux_std]
        self.aux_tokens = int(aux_tokens)
        self.aux_views = int(aux_views)
        self.aux_weight = float(aux_weight)


class _StockPatchEmbed(nn.Module):
    """Qwen2.5-VL's linear patch embedding (``proj``) and the patch geometry, to add to."""

    def __init__(self, patch: int, temporal: int, in_channels: int, embed_dim: int) -> None:
        super().__init__()
        self.patch_size, self.temporal_patch_size = patch, temporal
        self.in_channels, self.embed_dim = in_channels, embed_dim
        kernel = (temporal, patch, patch)
        self.proj = nn.Conv3d(in_channels, embed_dim, kernel_size=kernel, stride=kernel, bias=False)

    def patches(self, hidden_states: torch.Tensor) -> torch.Tensor:
        """``N × C × T × P × P`` from the processor's flattened patches."""
        p = self.patch_size
        return hidden_states.to(self.proj.weight.dtype).view(
            -1, self.in_channels, self.temporal_patch_size, p, p
        )

    def linear(self, x: torch.Tensor) -> torch.Tensor:
        """The stock embedding of :meth:`patches` output, ``N × embed_dim``."""
        return self.proj(x).view(-1, self.embed_dim)  # type: ignore[no-any-return]


class ConvPatchEmbed(_StockPatchEmbed):
    """Qwen2.5-VL's patch embedding plus a small convolutional stem on each patch.

    Takes the processor's flattened patches (``N × 3·T·P·P``) and returns ``N × embed_dim``:
    the stock linear embedding (``proj``, a ``Conv3d`` over the patch) plus three 3 × 3
    convolutions (stride 1, 2, 2; GELU) on the patch (the temporal copies averaged) and a
    linear map of their output.

    Args:
        patch_size: Patch side (pixels).
        temporal_patch_size: Frames per patch (images are repeated).
        in_channels: Image channels.
        embed_dim: Output width.
        channels: Channels of the first convolution.
    """

    def __init__(
        self,
        patch_size: int,
        temporal_patch_size: int,
        in_channels: int,
        embed_dim: int,
        channels: int = 16,
    ) -> None:
        super().__init__(patch_size, temporal_patch_size, in_channels, embed_dim)
        c = channels
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, c, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(c, 2 * c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(2 * c, 4 * c, 3, stride=2, padding=1),
            nn.GELU(),
        )
        side = math.ceil(math.ceil(patch_size / 2) / 2)
        self.out = nn.Linear(4 * c * side * side, embed_dim)

    def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
        """Embed ``N`` flattened patches."""
        x = self.patches(hidden_states)
        conv = self.stem(x.mean(dim=2)).flatten(1)
        return self.linear(x) + self.out(conv)  # type: ignore[no-any-return]


class HighpassPatchEmbed(_StockPatchEmbed):
    """Qwen2.5-VL's patch embedding plus fixed high-pass statistics of each patch.

    Takes the processor's flattened patches (``N × 3·T·P·P``, normalised with ``mean`` and
    ``std``) and returns ``N × embed_dim``: the stock linear embedding (``proj``) plus a small
    learned map of :data:`HIGHPASS_FEATURES` fixed features per patch (:meth:`features`). The
    filters are not parameters: nothing trains them, and they are rebuilt from code on every
    load (plain constants turned into tensors on each call, never buffers: ``from_pretrained``
    builds a model on the meta device and leaves unsaved buffers uninitialised), so training
    and serving apply the same transform to what the processor gives.

    Args:
        patch_size: Patch side (pixels).
        temporal_patch_size: Frames per patch (images are repeated).
        in_channels: Image channels.
        embed_dim: Output width.
        hidden: Hidden width of the map of the features.
        mean: The processor's normalisation mean, per channel.
        std: The processor's normalisation deviation, per channel.
    """

    #: Brightness floor (of ``[0, 1]`` grey) under the division, so black views stay finite.
    EPS: Final = 0.02

    def __init__(
        self,
        patch_size: int,
        temporal_patch_size: int,
        in_channels: int,
        embed_dim: int,
        hidden: int = 64,
        mean: Sequence[float] = PIXEL_MEAN,
        std: Sequence[float] = PIXEL_STD,
    ) -> None:
        super().__init__(patch_size, temporal_patch_size, in_channels, embed_dim)
        if len(mean) != in_channels or len(std) != in_channels:
            raise ValueError(f"mean and std need {in_channels} values each")
        self.pixel_mean = tuple(float(v) for v in mean)
        self.pixel_std = tuple(float(v) for v in std)
        self.map = nn.Sequential(
            nn.Linear(HIGHPASS_FEATURES, hidden), nn.GELU(), nn.Linear(hidden, embed_dim)
        )

    def features(self, hidden_states: torch.Tensor) -> torch.Tensor:
        """The fixed ``N × HIGHPASS_FEATURES`` features of ``N`` flattened patches.

        Per patch: of each high-pass map (``|dx|``, ``|dy|``, ``|Laplacian|`` of the grey
        level, over the patch's mean brightness) the maximum, the mean of the top decile and the
        mean, then the patch's mean brightness; all as ``log(v + 1e-3)``. Edges within a patch
        only (each patch is filtered on its own, replicate-padded).
        """
        p, c = self.patch_size, self.in_channels
        x = hidden_states.float().view(-1, c, self.temporal_patch_size, p, p)
        mean = torch.tensor(self.pixel_mean, device=x.device).view(1, c, 1, 1)
        std = torch.tensor(self.pixel_std, device=x.device).view(1, c, 1, 1)
        rgb = x.mean(dim=2) * std + mean
        grey = rgb.mean(dim=1, keepdim=True).clamp(0.0, 1.0)
        padded = nn.functional.pad(grey, (1, 1, 1, 1), mode="replicate")
        light = grey.mean(dim=(2, 3), keepdim=True) + self.EPS
        edges = nn.functional.conv2d(padded, highpass_filters(x.device)).abs() / light
        flat = edges.flatten(2)
        top = flat.topk(max(1, flat.shape[-1] // 10), dim=-1).values
        stats = torch.cat(
            [flat.amax(dim=-1), top.mean(dim=-1), flat.mean(dim=-1), grey.flatten(1).mean(1, True)],
            dim=1,
        )
        return torch.log(stats + 1e-3)

    def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
        """Embed ``N`` flattened patches."""
        x = self.patches(hidden_states)
        linear = self.linear(x)
        return linear + self.map(self.features(x).to(linear.dtype))  # type: ignore[no-any-return]


#: Features per patch of :class:`HighpassPatchEmbed` (3 maps × 3 statistics + brightness).
HIGHPASS_FEATURES: Final = 10


def highpass_filters(device: torch.device | str = "cpu") -> torch.Tensor:
    """The fixed ``3 × 1 × 3 × 3`` kernels: horizontal and vertical differences, a Laplacian."""
    filters = torch.zeros(3, 1, 3, 3, device=device)
    filters[0, 0, 1, 1:] = torch.tensor([-1.0, 1.0])
    filters[1, 0, 1:, 1] = torch.tensor([-1.0, 1.0])
    filters[2, 0] = torch.tensor([[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]])
    return filters


class AuxHead(nn.Module):
    """Regresses ``k`` image variables from the merged vision tokens of each sample's views.

    Each token is mapped to 16 features (GELU); the head reads them in order (where things
    are: the needle offset) and pooled over each view's tokens, the maximum and the mean
    (how sharp or bright the view is wherever its edges lie), through a 64-wide hidden layer.

    Args:
        width: Width of a merged vision token.
        tokens: Tokens per view.
        views: Views per sample.
        k: Outputs.
    """

    def __init__(self, width: int, tokens: int, views: int, k: int) -> None:
        super().__init__()
        self.tokens, self.views = tokens, views
        self.token = nn.Sequential(nn.Linear(width, 16), nn.GELU())
        self.mix = nn.Sequential(
            nn.Linear(16 * tokens * views + 2 * 16 * views, 64), nn.GELU(), nn.Linear(64, k)
        )

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """``B × (views·tokens) × width`` → ``B × k``."""
        h = self.token(feats)
        per_view = h.view(h.shape[0], self.views, self.tokens, -1)
        pooled = torch.cat([per_view.amax(dim=2), per_view.mean(dim=2)], dim=-1).flatten(1)
        return self.mix(torch.cat([h.flatten(1), pooled], dim=1))  # type: ignore[no-any-return]


class MedvlaQwen2_5_VLForConditionalGeneration(Qwen2_5_VLForConditionalGeneration):  # type: ignore[misc, no-untyped-call, unused-ignore]
    """Qwen2.5-VL with the vision aids of :class:`MedvlaQwen2_5_VLConfig`.

    ``forward`` takes ``aux_targets`` and ``aux_mask`` (``B × K``) beside the usual inputs;
    with both and a head, the weighted auxiliary loss is added to ``loss`` and reported as
    ``aux_loss``. Without them it is Qwen2.5-VL's forward.
    """

    config_class = MedvlaQwen2_5_VLConfig

    def __init__(self, config: MedvlaQwen2_5_VLConfig) -> None:
        super().__init__(config)
        vision: Any = config.vision_config
        if config.vision_stem == "conv":
            self.model.visual.patch_embed = ConvPatchEmbed(
                int(vision.patch_size),
                int(vision.temporal_patch_size),
                int(vision.in_channels),
                int(vision.hidden_size),
                config.stem_channels,
            )
        elif config.vision_stem == "highpass":
            self.model.visual.patch_embed = HighpassPatchEmbed(
                int(vision.patch_size),
                int(vision.temporal_patch_size),
                int(vision.in_channels),
                int(vision.hidden_size),
                4 * config.stem_channels,
                config.pixel_mean,
                config.pixel_std,
            )
        self.aux_head: nn.Module | None = None
        k = len(config.aux_names)
        if k:
            if config.aux_tokens < 1:
                raise ValueError("aux_tokens must be positive when the auxiliary head is on")
            self.aux_head = AuxHead(
                int(vision.out_hidden_size), config.aux_tokens, config.aux_views, k
            )
        self._vision_out: torch.Tensor | None = None
        self.model.visual.register_forward_hook(self._keep_vision_out)
        self.post_init()  # type: ignore[no-untyped-call, unused-ignore]

    def _keep_vision_out(self, module: Any, args: Any, output: Any) -> None:
        if self.aux_head is not None and self.training:
            self._vision_out = getattr(output, "pooler_output", None)

    def _take_vision_out(self) -> torch.Tensor | None:
        feats, self._vision_out = self._vision_out, None
        return feats

    def forward(
        self,
        *args: Any,
        aux_targets: torch.Tensor | None = None,
        aux_mask: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> Any:
        """Qwen2.5-VL's forward, plus the auxiliary loss when targets are given."""
        self._vision_out = None
        out = super().forward(*args, **kwargs)
        feats = self._take_vision_out()
        if self.aux_head is None or aux_targets is None or feats is None:
            return out
        c = self.config
        batch = aux_targets.shape[0]
        expected = batch * c.aux_views * c.aux_tokens
        if feats.shape[0] != expected:
            raise ValueError(
                f"the auxiliary head reads {c.aux_views} views of {c.aux_tokens} tokens per "
                f"sample; got {feats.shape[0]} vision tokens for {batch} samples (train at the "
                "image size the head was built for)"
            )
        pred = self.aux_head(feats.view(batch, c.aux_views * c.aux_tokens, -1))
        mask = torch.ones_like(aux_targets) if aux_mask is None else aux_mask.to(pred.dtype)
        err = (pred - aux_targets.to(pred.dtype)) ** 2 * mask
        aux = err.sum() / mask.sum().clamp(min=1.0)
        if out.loss is not None:
            out.loss = out.loss + c.aux_weight * aux
        if isinstance(out, ModelOutput):
            out["aux_loss"] = aux.detach()
        return out


def aux_target_names(spec_id: str) -> list[str]:
    """What the head predicts: the spec's ``task.image_variables``."""
    from medvla_safety.runtime.spec import load_spec

    return list(load_spec(spec_id).task.image_variables)


def _raw(
    state: Mapping[str, Any], names: Sequence[str], units: Mapping[str, str | None]
) -> list[float]:
    out = []
    for name in names:
        value = state.get(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            out.append(math.nan)
            continue
        v = float(value)
        if units.get(name) == "um":
            v = math.copysign(math.log1p(abs(v) / UM_SCALE), v)
        out.append(v)
    return out


def aux_targets(
    rows: Sequence[Mapping[str, Any]],
    names: Sequence[str],
    units: Mapping[str, str | None],
    stats: tuple[Sequence[float], Sequence[float]] | None = None,
) -> tuple[list[list[float]], list[list[float]], tuple[list[float], list[float]]]:
    """Standardised targets and masks for ``rows`` (dataset rows with a JSON ``state``).

    Args:
        rows: Rows with ``state`` (JSON text or a mapping).
        names: The image variables, in head order.
        units: Each variable's unit (``"um"`` gets the signed log map).
        stats: ``(mean, std)`` to standardise with; None computes them from ``rows``.

    Returns:
        ``(targets, masks, (mean, std))``; a target is masked (0) where the state lacks the
        variable or the camera is down (``camera_ok`` false: black views).

    Example:
        >>> rows = [{"state": {"camera_ok": True, "e": 0.2}}, {"state": '{"e": 0.4}'}]
        >>> t, m, (mean, std) = aux_targets(rows, ["e"], {"e": None})
        >>> [round(x[0], 3) for x in t], [round(v, 3) for v in mean], m
        ([-1.0, 1.0], [0.3], [[1.0], [1.0]])
    """
    raws, masks = [], []
    for row in rows:
        state = row["state"]
        s = json.loads(state) if isinstance(state, str) else dict(state)
        values = _raw(s, names, units)
        live = s.get("camera_ok", True) is not False
        masks.append([1.0 if live and not math.isnan(v) else 0.0 for v in values])
        raws.append(values)
    if stats is None:
        mean, std = [], []
        for j in range(len(names)):
            col = [r[j] for r, m in zip(raws, masks, strict=True) if m[j]]
            mu = sum(col) / len(col) if col else 0.0
            var = sum((x - mu) ** 2 for x in col) / len(col) if col else 1.0
            mean.append(mu)
            std.append(math.sqrt(var) if var > 1e-12 else 1.0)
    else:
        mean, std = [float(v) for v in stats[0]], [float(v) for v in stats[1]]
    targets = [
        [0.0 if not m[j] else (r[j] - mean[j]) / std[j] for j in range(len(names))]
        for r, m in zip(raws, masks, strict=True)
    ]
    return targets, masks, (mean, std)


def register() -> None:
    """Register the config and model with the transformers auto classes (idempotent)."""
    auto_config: Any = AutoConfig
    auto_model: Any = AutoModelForImageTextToText
    auto_config.register(MODEL_TYPE, MedvlaQwen2_5_VLConfig, exist_ok=True)
    auto_model.register(
        MedvlaQwen2_5_VLConfig, MedvlaQwen2_5_VLForConditionalGeneration, exist_ok=True
    )


register()
