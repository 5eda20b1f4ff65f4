import pytest


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """A tiny prior trained for a few steps: exercises every code path in seconds (not its quality)."""
    from seqprior.checkpoint import export_weights
    from seqprior.config import get_preset, with_overrides
    from seqprior.training import Trainer
    out = tmp_path_factory.mktemp("tiny_run")
    p = with_overrides(get_preset("tiny"), train={"steps": 3, "ckpt_every": 3, "val_every": 100})
    Trainer(p, out, device="cpu", log=lambda *a: None).run()
    export_weights(out / "last.pt", out / "prior.pt")
    return out / "prior.pt"
