"""The README's Python example runs as written (on the shipped checkpoint and example)."""
import re
from pathlib import Path

import pytest

from seqprior.prior import DEFAULT_CHECKPOINT

ROOT = Path(__file__).resolve().parent.parent


def _python_example() -> str:
    text = (ROOT / "README.md").read_text()
    match = re.search(r"^Python:\n```python\n(.*?)^```", text, re.S | re.M)
    assert match, "README.md: no ```python block after 'Python:'"
    return match.group(1)


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no shipped checkpoint")
def test_readme_python_example_runs(tmp_path, monkeypatch):
    (tmp_path / "assets").symlink_to(ROOT / "assets")      # its paths are relative to the repository
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_python_example(), "README.md", "exec"), scope)
    T = scope["kp"].frames
    assert tuple(scope["motion"].joint_positions().shape) == (T, 22, 3)
    assert (tmp_path / "out.usda").stat().st_size > 0 and (tmp_path / "out.bvh").stat().st_size > 0
    done, samples, mask = scope["done"], scope["samples"], scope["mask"]
    assert done.frames == 120 and samples.batch == 4
    kept = done.joint_positions()[mask] - samples[0].joint_positions()[mask]
    assert float(kept.abs().max()) < 1e-4                   # the frames it was told to keep stay
