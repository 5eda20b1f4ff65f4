"""seqprior: a sequence-level diffusion prior for 3D skeletal motion from 2D keypoints."""
from .camera import Camera
from .motion import Motion

__all__ = ["Camera", "Motion", "Prior", "read_keypoints"]


def __getattr__(name):  # lazy: keep `import seqprior` light and torch-model free
    if name == "Prior":
        from .prior import Prior
        return Prior
    if name == "read_keypoints":
        from .keypoints import read_keypoints
        return read_keypoints
    raise AttributeError(name)
