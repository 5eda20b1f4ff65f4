"""Static pinhole camera in the gravity-view frame.

World ("gravity-view") frame: Y up, metres, the camera centre at the origin, +Z its viewing
direction projected on the ground. Camera frame is OpenCV's (x right, y down, z forward), so a
level camera has ``R_c2w = diag(-1, -1, 1)``. Pitch > 0 looks up, roll turns about the view axis.
Column-vector convention: ``X_world = R_c2w @ X_cam``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .rotations import axis_rotation


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    focal: float                 # pixels
    cx: float
    cy: float
    pitch: float = 0.0           # radians
    roll: float = 0.0            # radians

    @classmethod
    def from_image(cls, width: int, height: int, focal: float | None = None,
                   pitch: float = 0.0, roll: float = 0.0) -> "Camera":
        """Principal point at the image centre; ``focal=None`` means the default field of view
        (focal = image diagonal in pixels, about 53 degrees diagonal)."""
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        if focal is not None and not (focal > 0 and math.isfinite(focal)):
            raise ValueError(f"focal must be a positive number, got {focal}")
        f = float(focal) if focal is not None else default_focal(width, height)
        return cls(int(width), int(height), f, width / 2.0, height / 2.0, float(pitch), float(roll))

    def R_c2w(self, dtype=torch.float32, device=None) -> Tensor:
        """(3, 3) camera-to-world rotation."""
        t = lambda a: torch.tensor(a, dtype=dtype, device=device)  # noqa: E731
        flip = torch.diag(t([-1.0, -1.0, 1.0]))
        return axis_rotation("X", t(-self.pitch)) @ flip @ axis_rotation("Z", t(self.roll))

    def K(self, dtype=torch.float32, device=None) -> Tensor:
        return torch.tensor([[self.focal, 0, self.cx], [0, self.focal, self.cy], [0, 0, 1]],
                            dtype=dtype, device=device)

    def project(self, X: Tensor, min_depth: float = 1e-3) -> tuple[Tensor, Tensor]:
        """World points (..., 3) -> pixels (..., 2) and camera depth (...,)."""
        Xc = X @ self.R_c2w(X.dtype, X.device)          # row-vector form of R^T X
        z = Xc[..., 2]
        zc = z.clamp(min=min_depth)
        uv = torch.stack([self.focal * Xc[..., 0] / zc + self.cx, self.focal * Xc[..., 1] / zc + self.cy], -1)
        return uv, z

    def rays(self, uv: Tensor) -> Tensor:
        """Pixels (..., 2) -> unit viewing rays in the world frame (..., 3)."""
        xc = torch.stack([(uv[..., 0] - self.cx) / self.focal, (uv[..., 1] - self.cy) / self.focal,
                          torch.ones_like(uv[..., 0])], -1)
        rw = xc @ self.R_c2w(uv.dtype, uv.device).T
        return torch.nn.functional.normalize(rw, dim=-1)

    def ray_to_pixel(self, ray: Tensor) -> Tensor:
        """Inverse of ``rays``: world directions (..., 3) -> pixels (..., 2)."""
        return self.project(ray)[0]

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "focal": self.focal, "cx": self.cx,
                "cy": self.cy, "pitch": self.pitch, "roll": self.roll}


def default_focal(width: int, height: int) -> float:
    return math.hypot(width, height)
