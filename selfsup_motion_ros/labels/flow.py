"""Optical flow backends behind one interface: OpenCV DIS (default, CPU) and torchvision RAFT (local weights).

Every backend maps two (H, W, 3) uint8 RGB images to a ``FlowField`` at its working resolution (``field``; the
labels sample it at the points) or to an (H, W, 2) float32 flow [px] at full resolution (``__call__``): ``flow[v, u]``
is the displacement (du, dv) of pixel (u, v) of the first image into the second. An optional ``initial`` flow (e.g.
the ego flow of the LiDAR points, densified) seeds the estimate: DIS refines it, which keeps the large flows of fast
ego motion (100+ px in the side cameras at 14 m/s) within its reach; RAFT finds large motion itself and ignores it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from selfsup_motion_ros.labels.config import FlowConfig, working_scale, working_size
from selfsup_motion_ros.labels.ego_flow import FlowField

_RAFT_MIN_SIDE = 128
_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class FlowBackend(Protocol):
    """Dense optical flow from ``image0`` to ``image1``."""

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        """(w, h) [px] of the flow it computes for images of width x height px."""
        ...

    def field(self, image0: np.ndarray, image1: np.ndarray, *, initial: np.ndarray | None = None) -> FlowField:
        """The flow of two (H, W, 3) uint8 RGB (or (H, W) mono) images of equal size at ``working_size``,
        optionally seeded by an (h, w, 2) ``initial`` flow at that size [px of the full image]."""
        ...

    def __call__(self, image0: np.ndarray, image1: np.ndarray, *, initial: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 2) float32 flow [px] at full resolution, optionally seeded by an (H, W, 2) ``initial`` flow."""
        ...


class _WorkingResolution:
    """``__call__`` of a backend from its ``working_size`` and ``field``."""

    def __call__(self, image0: np.ndarray, image1: np.ndarray, *, initial: np.ndarray | None = None) -> np.ndarray:
        height, width = image0.shape[:2]  # the pair is checked by ``field``
        seed = None
        if initial is not None:
            if initial.shape != (height, width, 2):
                raise ValueError(f"initial flow must be ({height}, {width}, 2), got {initial.shape}")
            w, h = self.working_size(width, height)
            # Values stay in full-resolution pixels: only the grid shrinks.
            seed = cv2.resize(np.ascontiguousarray(initial, dtype=np.float32), (w, h), interpolation=cv2.INTER_AREA)
        return self.field(image0, image1, initial=seed).full()


def _check_pair(image0: np.ndarray, image1: np.ndarray) -> None:
    for image in (image0, image1):
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3) or min(image.shape[:2]) < 8:
            raise ValueError(f"optical flow needs (H, W) mono or (H, W, 3) RGB images of at least 8x8 px, got "
                             f"{image.shape}")
        if image.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"optical flow needs 8- or 16-bit images, got {image.dtype}")
    if image0.shape[:2] != image1.shape[:2]:
        raise ValueError(f"optical flow needs two images of one size, got {image0.shape} and {image1.shape}")


def _to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey of an RGB or mono, 8- or 16-bit image: a camera that switches between colour and grey
    frames, or sends 16-bit mono, still gives a comparable pair (16 bit -> 8 bit by a fixed scale, not per image,
    so that brightness stays constant across the pair)."""
    if image.dtype == np.uint16:
        image = (image // 257).astype(np.uint8)
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def warp_by_flow(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """(H, W) image sampled at each pixel plus its (H, W, 2) ``flow`` [px] (bilinear, border pixels repeated):
    the second image of a pair brought back onto the first where the flow is right."""
    height, width = image.shape[:2]
    if flow.shape != (height, width, 2):
        raise ValueError(f"flow must be ({height}, {width}, 2) to warp a {width}x{height} image, got {flow.shape}")
    grid = np.stack(np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)), axis=-1)
    return cv2.remap(image, grid + flow, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


class DisFlow(_WorkingResolution):
    """OpenCV DIS optical flow at a working resolution of the input (``scale``, at most ``max_width`` px wide when
    set). With ``warp`` an initial flow is not a seed: DIS measures the residual between the first image and the
    second warped back by it, and the flow is the initial one plus that residual. DIS starts from a seed only at
    its coarsest scale and refines patch by patch, so on a close, weakly textured surface (a parked car beside
    the ego, 100-200 px per frame) it comes out short; the residual of a static surface is near zero at any ego
    speed."""

    def __init__(self, *, preset: str = "fast", scale: float = 0.5, max_width: int = 0, warp: bool = False) -> None:
        if preset not in _DIS_PRESETS:
            raise ValueError(f"DIS preset must be one of {sorted(_DIS_PRESETS)}, got {preset!r}")
        if not 0 < scale <= 1:
            raise ValueError(f"DIS working scale must be in (0, 1], got {scale}")
        if max_width < 0:
            raise ValueError(f"DIS max_width must be >= 0 px (0 = scale alone), got {max_width}")
        self.preset = preset
        self.scale = scale
        self.max_width = max_width
        self.warp = warp
        self._dis = cv2.DISOpticalFlow_create(_DIS_PRESETS[preset])

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        return working_size(width, height, scale=self.scale, max_width=self.max_width)

    def field(self, image0: np.ndarray, image1: np.ndarray, *, initial: np.ndarray | None = None) -> FlowField:
        _check_pair(image0, image1)
        height, width = image0.shape[:2]
        g0, g1 = _to_gray(image0), _to_gray(image1)
        size = self.working_size(width, height)
        if size != (width, height):
            g0 = cv2.resize(g0, size, interpolation=cv2.INTER_AREA)
            g1 = cv2.resize(g1, size, interpolation=cv2.INTER_AREA)
        to_working = np.array([size[0] / width, size[1] / height], dtype=np.float32)
        seed = None
        if initial is not None:
            if initial.shape != (size[1], size[0], 2):
                raise ValueError(f"initial flow must be at the working size ({size[1]}, {size[0]}, 2), got "
                                 f"{initial.shape}")
            # DIS refines a flow given in the output argument (same size, float32, 2 channels), in its own pixels.
            seed = np.ascontiguousarray(initial * to_working, dtype=np.float32)
        if seed is not None and self.warp:
            flow = seed + self._dis.calc(g0, warp_by_flow(g1, seed), None)
        else:
            flow = self._dis.calc(g0, g1, seed)
        return FlowField((flow / to_working).astype(np.float32, copy=False), (width, height))


class RaftFlow(_WorkingResolution):
    """torchvision RAFT (``raft_small`` / ``raft_large``) with weights from a local state-dict file.

    Raises:
        FileNotFoundError: naming the expected weights file when it is missing (nothing is downloaded).
    """

    def __init__(self, *, weights: str | Path, model: str = "raft_large", scale: float = 1.0, iters: int = 12,
                 device: str = "cpu", max_width: int = 0) -> None:
        import torch
        from torchvision.models import optical_flow

        if model not in ("raft_small", "raft_large"):
            raise ValueError(f"RAFT model must be 'raft_small' or 'raft_large', got {model!r}")
        path = Path(weights) if weights else None
        if path is None or not path.is_file():
            raise FileNotFoundError(
                f"RAFT weights file not found: {str(path) if path else '(labels.flow.raft_weights is empty)'}; "
                f"save a {model} state dict there (e.g. torchvision's Raft_Large_Weights.C_T_SKHT_K_V2, "
                f"torch.save(model.state_dict(), path)) or use labels.flow.backend: dis")
        self._torch = torch
        self.scale = scale
        self.max_width = max_width
        self.iters = iters
        self.device = torch.device(device)
        net = getattr(optical_flow, model)(weights=None, progress=False)
        state = torch.load(path, map_location="cpu", weights_only=True)
        try:
            net.load_state_dict(state)
        except RuntimeError as err:
            raise ValueError(f"RAFT weights {path} do not fit {model}: {err}") from err
        self._net = net.eval().to(self.device)

    def _prepare(self, image: np.ndarray, size: tuple[int, int]):
        rgb = image if image.ndim == 3 and image.dtype == np.uint8 else np.repeat(_to_gray(image)[..., None], 3, axis=2)
        rgb = cv2.resize(rgb, (size[1], size[0]), interpolation=cv2.INTER_AREA) if rgb.shape[:2] != size else rgb
        t = self._torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float()
        return (t / 127.5 - 1.0)[None].to(self.device)

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        # RAFT needs sides divisible by 8 and at least 128 px (its correlation pyramid); small images are upsampled.
        scale = working_scale(width, scale=self.scale, max_width=self.max_width)
        return tuple(max(_RAFT_MIN_SIDE, round(side * scale / 8) * 8) for side in (width, height))

    def field(self, image0: np.ndarray, image1: np.ndarray, *, initial: np.ndarray | None = None) -> FlowField:
        """As ``FlowBackend.field``; RAFT ignores ``initial``."""
        _check_pair(image0, image1)
        height, width = image0.shape[:2]
        w, h = self.working_size(width, height)
        with self._torch.inference_mode():
            flows = self._net(self._prepare(image0, (h, w)), self._prepare(image1, (h, w)),
                              num_flow_updates=self.iters)
        flow = flows[-1][0].permute(1, 2, 0).cpu().numpy().astype(np.float32)
        return FlowField(flow * np.array([width / w, height / h], dtype=np.float32), (width, height))


def make_flow_backend(config: FlowConfig) -> FlowBackend:
    """The backend that ``config.backend`` names."""
    if config.backend == "dis":
        return DisFlow(preset=config.dis_preset, scale=config.scale, max_width=config.max_width,
                       warp=config.ego_warp)
    if config.backend == "raft":
        return RaftFlow(weights=config.raft_weights, model=config.raft_model, scale=config.scale,
                        iters=config.raft_iters, device=config.device, max_width=config.max_width)
    raise ValueError(f"labels.flow.backend must be 'dis' or 'raft', got {config.backend!r}")
