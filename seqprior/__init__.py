"""seqprior: a sequence-level diffusion prior for 3D skeletal motion from 2D keypoints."""
from importlib import metadata as _metadata

__all__ = ["Camera", "Motion", "Prior", "read_keypoints", "__version__"]

try:
    __version__ = _metadata.version("seqprior")
except _metadata.PackageNotFoundError:        # run from a source tree that was never installed
    __version__ = "unknown"

_LAZY = {"Camera": ".camera", "Motion": ".motion", "Prior": ".prior", "read_keypoints": ".keypoints"}


def __getattr__(name):  # lazy: `import seqprior` stays light (no torch) until a name is used
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(name)
