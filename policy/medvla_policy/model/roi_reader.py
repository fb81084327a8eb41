"""The learned ROI reader (issue 25 §2): a small CNN that reads the image variables off the ROI.

The VLM trained on the views and the ROI images did not read the needle (readout r 0.10): a
from-scratch tower does not learn sub-pixel position from a few thousand rows. This reader
does, and its estimate reaches the language half **as tokens**: in ROI mode with a reader, the
prompt (:data:`medvla_policy.prompt.READER_PROMPT_VERSION`) carries one line,
``roi reading: exposure=0.49 focus=0.77 err_x_um=+3.2 err_y_um=-10.1`` or
``roi reading: unreadable``, computed by :meth:`RoiReaderModel.reading` from the two ROI images
at training time (the row's) and at serving time (the proposer's, cut from the plant's frames).

**The network** (the design of ``benchmarks/vision_roi_probe.py``): per camera, the ROI's
luminance, normalised per image, goes through two convolutions to two heatmaps; a spatial
soft-argmax gives the needle's expected column in the tip window and the hole's in the hole
window; a linear head per axis maps the two columns to ``err_x_um`` (camera 1) and ``err_y_um``
(camera 2, mirrored so its columns run the same way). Exposure and focus come from a global
branch on the raw luminance: fixed brightness and sharpness statistics (mean, spread, mean
gradient and Laplacian magnitudes) and a learned convolution's pooled responses, through a
small MLP. Trained on the training split only, targets from the rows' ``state``; seeded and
deterministic on one thread.

**Unreadable** (never a number): the camera is down (``camera_ok`` false in the state, which
the prompt shows anyway), an ROI image is black or noisy (:func:`roi_flags`, the checks of
:func:`medvla_policy.roi.build_roi` that the pixels alone decide), or, at serving time, the
ROI built from the plant's frames is flagged (black, no stamp, frozen, noisy).

Saved as ``roi_reader.safetensors`` in the model folder; its sha256 is the manifest's
``roi_reader.sha256``, checked before it loads (:func:`load_reader`).

torch and safetensors load when a reader is built or loaded; numpy only otherwise.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from medvla_policy.model.model_folder import READER_FILE
from medvla_policy.model.roi_reading import READER_TARGETS, UNREADABLE, format_reading
from medvla_policy.roi_layout import ROI_IMAGES, ROI_SENSOR_SIZE, RoiLayout
from medvla_safety.canonical import sha256_file

__all__ = [
    "READER_FILE",
    "READER_TARGETS",
    "READER_VERSION",
    "UNREADABLE",
    "RoiReaderModel",
    "RoiServing",
    "format_reading",
    "load_reader",
    "roi_flags",
    "train_reader",
]

#: The reader's format: network and inputs. Bump when either changes (the line's wording is
#: versioned by the prompt version, :data:`medvla_policy.prompt.READER_PROMPT_VERSION`).
READER_VERSION: Final = "roi-reader-v2"
#: The ROI's offsets are learnt clipped to this (µm): a needle further out is not in the ROI.
OFFSET_CLIP_UM: Final = 150.0
#: Beyond this (µm) the ROI's reading gives way to the views' (coarse) one.
FINE_LIMIT_UM: Final = 120.0
#: Beyond this offset on the *other* axis (µm) the tip leaves the ROI's tip window vertically
#: (the microscopes look down at 30°: a needle 190 µm nearer or further moves 95 µm up or
#: down in the image), so the views' reading is used on both axes.
DEPTH_LIMIT_UM: Final = 150.0
#: The views' offsets are learnt clipped to this (µm).
COARSE_CLIP_UM: Final = 450.0
_OFFSET_SCALE: Final = 100.0
_VOLATILE: Final = ("seconds",)  # info left out of the file (it varies from run to run)
_BLACK_MAX_DN: Final = 3
_NOISE_FLAG_DN: Final = 8.0

Array = npt.NDArray[Any]


def roi_flags(images: Sequence[Any]) -> tuple[str, str]:
    """Per ROI image, ``"ok"``, ``"black"`` or ``"noisy"``: the faults its pixels show.

    The checks of :func:`medvla_policy.roi.build_roi` that need no frame stamp (a frozen or
    stamp-less camera shows only in the frames' counters, which the cut images no longer hold).
    """
    from medvla_policy.roi import frame_noise_dn

    out: list[str] = []
    for img in images:
        a = np.asarray(img)
        if int(a.max()) <= _BLACK_MAX_DN:
            out.append("black")
        elif frame_noise_dn(a[:, :, 1].astype(np.float32)) > _NOISE_FLAG_DN:
            out.append("noisy")
        else:
            out.append("ok")
    return out[0], out[1]


def _luminance(images: Sequence[Any]) -> Array:
    """``(2, H, W)`` float32 luminance in [0, 1]; camera 2 mirrored (its right is -y)."""
    lum = np.stack([np.asarray(im, dtype=np.float32).mean(axis=-1) / 255.0 for im in images])
    lum[1] = lum[1, :, ::-1]
    return np.ascontiguousarray(lum)


def _hole_rows(side: int) -> slice:
    """The hole window's rows in a ``side`` px view."""
    _, (hole, _) = RoiLayout().windows(side, side)
    return hole


def _inputs(images: Sequence[Any]) -> tuple[Array, Array]:
    """The network's inputs from the two views and the two ROI images.

    The ROI images whole, and the views from their top row down to the hole window's last,
    over their full width (for a needle beyond the ROI: the needle anywhere above the film,
    whatever its offset on the other axis does to its row), as luminance, camera 2 mirrored.
    """
    views, roi = images[:2], images[-ROI_IMAGES:]
    side = int(np.asarray(views[0]).shape[0])
    v = _luminance(views)
    return _luminance(roi), np.ascontiguousarray(v[:, : _hole_rows(side).stop])


def _fit_views(images: Sequence[Any], side: int) -> list[Any]:
    """The images with views an integer multiple of ``side`` box-averaged down to it.

    The plant delivers 256 px views where the training set was rendered at 128 px; the
    microscope renders by averaging sub-pixels the same way. Any other size is left as it is
    (and read as ``unreadable``).
    """
    out = [np.asarray(im) for im in images]
    for k in range(min(2, len(out))):
        v = out[k]
        f = v.shape[0] // side if v.ndim == 3 and side > 0 else 0
        if f > 1 and v.shape[:2] == (f * side, f * side):
            acc = v.astype(np.uint32).reshape(side, f, side, f, v.shape[2]).sum(axis=(1, 3))
            out[k] = ((acc + f * f // 2) // (f * f)).astype(np.uint8)
    return out


def _tip_rows() -> int:
    (tip, _), _ = RoiLayout().windows(*ROI_SENSOR_SIZE)
    return int(tip.stop - tip.start)


_N_STATS: Final = 7  # per camera: 4 blur-scale gradient energies, hole, ROI and view means


def _network(tip_rows: int, width: int, view_side: int = 128) -> Any:
    """The reader's torch module (built on demand: torch loads here)."""
    import torch
    from torch import nn

    stride = 2
    split = -(-tip_rows // stride)
    view_split = -(-_hole_rows(view_side).start // stride)  # needle above, hole below

    def body(s: int | tuple[int, int]) -> Any:
        return nn.Sequential(
            nn.Conv2d(1, 16, 5, stride=s, padding=2),
            nn.ReLU(),
            nn.Conv2d(16, 16, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 2, 3, padding=1),
        )

    def heads(k: float) -> Any:
        pair = nn.ModuleList([nn.Linear(2, 1), nn.Linear(2, 1)])
        with torch.no_grad():
            for head in pair:
                lin: Any = head
                lin.weight.copy_(torch.tensor([[k, -k]]))
                lin.bias.zero_()
        return pair

    def gauss(sigma: float) -> Any:
        r = max(1, math.ceil(3 * sigma))
        x = torch.arange(-r, r + 1, dtype=torch.float32)
        g = torch.exp(-0.5 * (x / sigma) ** 2)
        return g / g.sum()

    class Reader(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.body, self.coarse = body(stride), body((2, 1))
            self.log_temp = nn.Parameter(torch.tensor(1.5))
            self.log_temp_coarse = nn.Parameter(torch.tensor(1.5))
            p = RoiLayout().pixel_um(ROI_SENSOR_SIZE[0])
            self.fine_heads = heads(width / 2 * p / _OFFSET_SCALE)
            self.coarse_heads = heads(view_side / 2 * RoiLayout().pixel_um(view_side) / 100.0)
            self.blurs = [gauss(s) for s in (1.0, 2.0, 4.0)]
            self.register_buffer("stats_mu", torch.zeros(2 * _N_STATS))
            self.register_buffer("stats_sd", torch.ones(2 * _N_STATS))
            self.mlp = nn.Sequential(nn.Linear(2 * _N_STATS, 64), nn.ReLU(), nn.Linear(64, 2))
            self.linear = nn.Linear(2 * _N_STATS, 2)  # brightness is close to linear in them

        @staticmethod
        def _columns(maps: Any, temp: Any) -> Any:
            b, h, w = maps.shape
            prob = torch.softmax(maps.reshape(b, h * w) * temp.exp(), dim=-1)
            cols = torch.linspace(-1.0, 1.0, w)
            return (prob.reshape(b, h, w).sum(dim=1) * cols).sum(dim=-1)

        def _keypoints(self, img: Any, net: Any, temp: Any, cut: int, pair: Any) -> Any:
            b = img.shape[0]
            flat = img.reshape(b * 2, 1, *img.shape[2:])
            mean = flat.mean(dim=(2, 3), keepdim=True)
            std = flat.std(dim=(2, 3), keepdim=True)
            maps = net((flat - mean) / (std + 1e-3))
            ex = torch.stack(
                [self._columns(maps[:, 0, :cut], temp), self._columns(maps[:, 1, cut:], temp)], 1
            ).reshape(b, 2, 2)
            return torch.cat([pair[0](ex[:, 0]), pair[1](ex[:, 1])], dim=1)

        def stats(self, roi: Any, view: Any) -> Any:
            """Per camera: gradient energies of the hole window at 4 blurs, 3 means."""
            b = roi.shape[0]
            hole_win = roi[:, :, tip_rows:].reshape(b * 2, 1, -1, roi.shape[-1])
            out = []
            for g in [None, *self.blurs]:
                z = hole_win
                if g is not None:
                    r = (len(g) - 1) // 2
                    z = nn.functional.conv2d(z, g.reshape(1, 1, 1, -1), padding=(0, r))
                    z = nn.functional.conv2d(z, g.reshape(1, 1, -1, 1), padding=(r, 0))
                    z = z[:, :, r:-r, r:-r]
                gx = z[:, :, :-1, 1:] - z[:, :, :-1, :-1]
                gy = z[:, :, 1:, :-1] - z[:, :, :-1, :-1]
                out.append(torch.log((gx * gx + gy * gy).mean(dim=(1, 2, 3)) + 1e-8))
            out += [
                hole_win.mean(dim=(1, 2, 3)),
                roi.reshape(b * 2, -1).mean(dim=1),
                view.reshape(b * 2, -1).mean(dim=1),
            ]
            return torch.stack(out, 1).reshape(b, 2 * _N_STATS)

        def forward(self, roi: Any, view: Any) -> Any:
            fine = self._keypoints(roi, self.body, self.log_temp, split, self.fine_heads)
            coarse = self._keypoints(
                view, self.coarse, self.log_temp_coarse, view_split, self.coarse_heads
            )
            z = (self.stats(roi, view) - self.stats_mu) / self.stats_sd
            glob = self.mlp(z) + self.linear(z)
            # exposure, focus, fine err_x, err_y (/100 µm), coarse err_x, err_y (/100 µm)
            return torch.cat([glob, fine, coarse], dim=1)

    return Reader()


@dataclass
class RoiReaderModel:
    """A trained reader: the torch module and what it was trained with.

    Attributes:
        net: The torch module.
        info: Its metadata (version, shapes, training figures), saved with the weights.
    """

    net: Any
    info: dict[str, Any]

    def estimate(self, images: Sequence[Any]) -> dict[str, float]:
        """The four estimates from the two views and the two ROI images (no fault check).

        The offsets are the ROI's (fine) reading; where the views' (coarse) reading puts the
        needle beyond :data:`FINE_LIMIT_UM` on that axis (near the ROI's edge or past it: the
        fine reading of a needle it does not hold means nothing), or beyond
        :data:`DEPTH_LIMIT_UM` on the other (the tip above or below the tip window), the
        coarse one.
        """
        import torch

        roi, view = _inputs(images)
        with torch.inference_mode():
            out = self.net(torch.from_numpy(roi)[None], torch.from_numpy(view)[None])[0]
        o = [float(v) for v in out.tolist()]
        fine_x, fine_y, coarse_x, coarse_y = (v * _OFFSET_SCALE for v in o[2:])

        def pick(fine: float, coarse: float, other: float) -> float:
            inside = abs(coarse) <= FINE_LIMIT_UM and abs(other) <= DEPTH_LIMIT_UM
            return fine if inside else coarse

        return {
            "exposure": o[0],
            "focus": o[1],
            "err_x_um": pick(fine_x, coarse_x, coarse_y),
            "err_y_um": pick(fine_y, coarse_y, coarse_x),
        }

    def reading(
        self,
        images: Sequence[Any],
        state: Mapping[str, Any],
        status: Sequence[str] | None = None,
        limits: Mapping[str, float] | None = None,
    ) -> str:
        """The prompt's line for one cycle: the estimate, or ``unreadable``.

        Args:
            images: The two views then the two ROI images (``H×W×3`` uint8).
            state: The cycle's state (its ``camera_ok``; the prompt shows it too).
            status: The ROI's fault flags where the frames were cut this cycle
                (:attr:`medvla_policy.roi.Roi.status`); None for images already cut.
            limits: The spec's limits for the line's words
                (:func:`~medvla_policy.model.roi_reading.reading_limits`).
        """
        images = _fit_views(images, int(self.info["view_side"]))
        shapes = [np.asarray(im).shape for im in images]
        roi_shape = (int(self.info["height"]), int(self.info["width"]), 3)
        side = int(self.info["view_side"])
        if shapes != [(side, side, 3)] * 2 + [roi_shape] * ROI_IMAGES:
            return format_reading(None)
        if state.get("camera_ok") is False:
            return format_reading(None)
        if status is not None and any(s != "ok" for s in status):
            return format_reading(None)
        if any(f != "ok" for f in roi_flags(images[-ROI_IMAGES:])):
            return format_reading(None)
        return format_reading(self.estimate(images), limits)

    def save(self, folder: str | Path) -> str:
        """Write :data:`READER_FILE` into ``folder``; its sha256."""
        from safetensors.torch import save_file

        path = Path(folder) / READER_FILE
        tensors = {k: v.detach().contiguous() for k, v in self.net.state_dict().items()}
        # the file holds what was trained, not how long it took: same seed, same bytes
        kept = {k: v for k, v in self.info.items() if k not in _VOLATILE}
        save_file(tensors, str(path), metadata={"info": json.dumps(kept, sort_keys=True)})
        return sha256_file(path)


def load_reader(folder: str | os.PathLike[str], sha256: str) -> RoiReaderModel:
    """The reader saved in a model folder, checked against the sha256 its manifest records.

    Raises:
        ModelFolderError: The file is missing, changed since training, or not a reader of
            :data:`READER_VERSION`.
    """
    from medvla_policy.errors import ModelFolderError

    path = Path(folder) / READER_FILE
    if not path.is_file():
        raise ModelFolderError(str(folder), f"its manifest names an ROI reader but {path.name} "
                               "is missing; retrain with --roi-reader")  # fmt: skip
    if sha256_file(path) != sha256:
        raise ModelFolderError(
            str(folder), f"{READER_FILE} changed since training (sha256 differs from the "
            "manifest's roi_reader.sha256); retrain, or restore the file"
        )  # fmt: skip
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata() or {}
    info = json.loads(meta.get("info", "{}"))
    if info.get("version") != READER_VERSION:
        found = info.get("version")
        raise ModelFolderError(
            str(folder),
            f"{READER_FILE} is {found!r}, this version reads {READER_VERSION!r}; retrain",
        )
    net = _network(int(info["tip_rows"]), int(info["width"]), int(info["view_side"]))
    net.load_state_dict(load_file(str(path)), strict=True)
    net.eval()
    return RoiReaderModel(net, info)


def _targets(state: Mapping[str, Any]) -> list[float]:
    def clip(v: Any, c: float) -> float:
        return max(-c, min(c, float(v))) / _OFFSET_SCALE

    x, y = state["err_x_um"], state["err_y_um"]
    return [
        float(state["exposure"]),
        float(state["focus"]),
        clip(x, OFFSET_CLIP_UM),
        clip(y, OFFSET_CLIP_UM),
        clip(x, COARSE_CLIP_UM),
        clip(y, COARSE_CLIP_UM),
    ]


def _in_roi(y: Any) -> Any:
    """Per row and axis, 1 where the ROI holds the needle (the fine reading is learnt there).

    Its offset within the ROI (the clipped target below :data:`OFFSET_CLIP_UM`) and the
    other axis's within :data:`DEPTH_LIMIT_UM` plus a margin (the tip inside the window).
    """
    coarse = y[:, 4:].abs() * _OFFSET_SCALE
    own = coarse < OFFSET_CLIP_UM
    other = coarse.flip(1) <= DEPTH_LIMIT_UM + 20.0
    return (own & other).float()


def _readable_rows(rows: Any) -> tuple[list[Array], list[Array], list[list[float]]]:
    rois, views, ys = [], [], []
    for row in rows:
        state = json.loads(row["state"]) if isinstance(row["state"], str) else dict(row["state"])
        images = [np.asarray(im.convert("RGB"), dtype=np.uint8) for im in row["images"]]
        if state.get("camera_ok") is False or any(
            f != "ok" for f in roi_flags(images[-ROI_IMAGES:])
        ):
            continue
        roi, view = _inputs(images)
        rois.append(roi)
        views.append(view)
        ys.append(_targets(state))
    return rois, views, ys


def train_reader(
    rows: Any, *, seed: int = 0, epochs: int = 20, batch_size: int = 32, lr: float = 3e-3
) -> RoiReaderModel:
    """Train a reader on dataset rows (the training split): their images and ``state``.

    Rows the reader would call unreadable (camera down, black or noisy ROI) are left out.
    Deterministic for a seed (torch on one thread while it trains).

    Args:
        rows: ``datagen`` rows with ``images`` (the views, then the two ROI images) and
            ``state`` (JSON text or a mapping).
        seed: Seeds the weights and the order.
        epochs: Passes over the readable rows.
        batch_size: Rows per step.
        lr: Peak learning rate (one-cycle schedule).

    Raises:
        ValueError: No row is readable, or the views are not square.
    """
    import torch
    from torch import nn

    rois, views, ys = _readable_rows(rows)
    if not rois:
        raise ValueError("no training row has a readable ROI (camera up, not black or noisy)")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(seed)
        xr: Any = torch.from_numpy(np.stack(rois))
        xv: Any = torch.from_numpy(np.stack(views))
        y = torch.tensor(ys, dtype=torch.float32)
        held = _in_roi(y)
        side = int(np.asarray(rows[0]["images"][0]).shape[1])
        net = _network(_tip_rows(), int(xr.shape[-1]), side)
        with torch.no_grad():
            pairs = zip(xr.split(256), xv.split(256), strict=True)
            stats = torch.cat([net.stats(a, b) for a, b in pairs])
            net.stats_mu.copy_(stats.mean(dim=0))
            net.stats_sd.copy_(stats.std(dim=0) + 1e-4)
        steps = max(1, epochs * math.ceil(len(y) / batch_size))
        opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps)
        gen = torch.Generator().manual_seed(seed)
        t0, step, last = time.perf_counter(), 0, 0.0
        while step < steps:
            order: Any = torch.randperm(len(y), generator=gen)
            for idx in order.split(batch_size):
                if step >= steps:
                    break
                out, want = net(xr[idx], xv[idx]), y[idx]
                fine = nn.functional.smooth_l1_loss(
                    out[:, 2:4], want[:, 2:4], beta=0.02, reduction="none"
                )
                loss = (fine * held[idx]).sum() / held[idx].sum().clamp(min=1.0)
                loss = loss + nn.functional.smooth_l1_loss(out[:, 4:], want[:, 4:], beta=0.05)
                loss = loss + 4.0 * nn.functional.mse_loss(out[:, :2], want[:, :2])
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                step, last = step + 1, float(loss.detach())
        seconds = time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads)
    net.eval()
    with torch.inference_mode():
        fit = torch.cat([net(a, b) for a, b in zip(xr.split(256), xv.split(256), strict=True)])
    err = (fit - y).abs()
    mae = err.mean(dim=0).tolist()
    mae[2:4] = ((err[:, 2:4] * held).sum(dim=0) / held.sum(dim=0).clamp(min=1.0)).tolist()
    info = {
        "version": READER_VERSION,
        "targets": list(READER_TARGETS),
        "tip_rows": _tip_rows(),
        "width": int(xr.shape[-1]),
        "height": int(xr.shape[-2]),
        "view_side": side,
        "offset_clip_um": OFFSET_CLIP_UM,
        "coarse_clip_um": COARSE_CLIP_UM,
        "fine_limit_um": FINE_LIMIT_UM,
        "depth_limit_um": DEPTH_LIMIT_UM,
        "seed": seed,
        "epochs": epochs,
        "steps": steps,
        "rows": len(y),
        "seconds": round(seconds, 1),
        "final_loss": last,
        "train_mae": {
            "exposure": mae[0],
            "focus": mae[1],
            "fine_err_um": (mae[2] + mae[3]) / 2 * _OFFSET_SCALE,
            "coarse_err_um": (mae[4] + mae[5]) / 2 * _OFFSET_SCALE,
        },
        "parameters": sum(p.numel() for p in net.parameters()),
    }
    return RoiReaderModel(net, info)


class RoiServing:
    """What the ``vlm`` proposer runs each cycle in ROI mode: the crops and the reader's line.

    Args:
        folder: The model folder holding :data:`READER_FILE` (with ``sha256``).
        sha256: The manifest's ``roi_reader.sha256``; None: a model without a reader.
    """

    def __init__(
        self, folder: str | os.PathLike[str] | None = None, sha256: str | None = None
    ) -> None:
        from medvla_policy.model.model_folder import read_manifest
        from medvla_policy.roi import RoiReader

        self.cropper = RoiReader()
        self.model = load_reader(folder, sha256) if folder is not None and sha256 else None
        trained = read_manifest(folder) if self.model is not None and folder is not None else None
        #: Whether replies open with the reader's offsets (:meth:`prefix`): a CoT reader model.
        self.forces_readout = bool(trained is not None and trained.cot)
        #: Whether the prompt shows F(s) (False: a ``train --no-fs`` model, :meth:`asked`).
        self.shows_allowed = trained is None or trained.prompt_shows_allowed

    def asked(self, prompt: Any) -> Any:
        """The :class:`~medvla_policy.prompt.Prompt` as the model was trained to be asked.

        Itself, or without its F(s) line for a ``train --no-fs`` model
        (:func:`~medvla_policy.model.roi_reading.without_allowed`).
        """
        from dataclasses import replace

        from medvla_policy.model.roi_reading import without_allowed

        if self.shows_allowed:
            return prompt
        return replace(prompt, user=without_allowed(prompt.user), shown=())

    def attach(self, observation: Any, meta: dict[str, object]) -> tuple[Any, str | None]:
        """Cut the ROI (:meth:`medvla_policy.roi.RoiReader.attach`); then the reader's line.

        With a reader, ``meta`` gets ``roi_reading`` (the line) and ``roi_reader_s``.
        """
        shown, error = self.cropper.attach(observation, meta)
        if error is None and self.model is not None:
            t = time.perf_counter()
            meta["roi_reading"] = self.model.reading(
                shown.images, shown.state, self.cropper.status, self._limits(shown)
            )
            meta["roi_reader_s"] = time.perf_counter() - t
            meta["prompt_shows_allowed"] = self.shows_allowed
        return shown, error

    @staticmethod
    def _limits(observation: Any) -> dict[str, float] | None:
        from medvla_policy.model.roi_reading import reading_limits
        from medvla_policy.prompt import spec_for

        return reading_limits(spec_for(observation))

    def prefix(self, meta: Mapping[str, object]) -> str | None:
        """The reply's forced opening for this cycle's line (``meta["roi_reading"]``), or None.

        :func:`~medvla_policy.model.roi_reading.readout_prefix` of the line, for a CoT reader
        model (its training targets open with it); None without a reader, for a model trained
        without reasoning, and where the line says ``unreadable``.
        """
        from medvla_policy.model.roi_reading import readout_prefix

        line = meta.get("roi_reading")
        if not self.forces_readout or not isinstance(line, str):
            return None
        return readout_prefix(line)

    def line(self, observation: Any) -> str | None:
        """The reader's line for an input with its ROI images attached (None: no reader)."""
        if self.model is None:
            return None
        return self.model.reading(
            observation.images, observation.state, limits=self._limits(observation)
        )
