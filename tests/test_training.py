"""Training: a tiny overfit must reduce the loss; checkpoints round-trip; resume loses nothing."""
import pytest
import torch

from seqprior.checkpoint import export_weights, load_checkpoint
from seqprior.config import get_preset, with_overrides
from seqprior.data import TrainingData
from seqprior.model import Denoiser
from seqprior.motion import FeatureStats
from seqprior.prior import Prior
from seqprior.training import Trainer, train_step


def test_tiny_overfit_reduces_loss():
    p = get_preset("tiny")
    batch = TrainingData(p.data, seed=0).batch(torch.Generator().manual_seed(0))
    stats = FeatureStats.from_data(batch.x0)
    torch.manual_seed(0)
    model = Denoiser(p.model)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        loss, _ = train_step(model, batch, stats, p, torch.Generator().manual_seed(1), "cpu")  # same t, noise
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-5:]) < 0.5 * sum(losses[:5])


def test_resume_after_kill_matches_uninterrupted_run(tmp_path):
    p = with_overrides(get_preset("tiny"), train={"steps": 4, "ckpt_every": 2, "val_every": 100})
    full = Trainer(p, tmp_path / "full", device="cpu", log=lambda *a: None)
    full.run()
    killed = Trainer(p, tmp_path / "killed", device="cpu", log=lambda *a: None)
    killed.run(stop_at=2)   # last.pt written at step 2, then the process "dies"
    resumed = Trainer(p, tmp_path / "killed", device="cpu", resume=True, log=lambda *a: None)
    assert resumed.step == 2
    resumed.run()
    for a, b in zip(full.model.state_dict().values(), resumed.model.state_dict().values()):
        assert torch.equal(a, b)
    ck = load_checkpoint(tmp_path / "killed" / "last.pt")
    assert ck["step"] == 4 and ck["config"] == p.to_dict()
    assert {"model", "ema", "optimizer", "rng", "stats", "schema_version"} <= set(ck)
    assert (tmp_path / "killed" / "loss.png").stat().st_size > 0
    done = Trainer(p, tmp_path / "killed", device="cpu", resume=True, log=lambda *a: None).run()
    assert done["step"] == 4 and done["loss"] == ck["history"]["loss"][-1]      # finished: its last loss


def test_exported_checkpoint_loads_as_prior(tmp_path):
    p = with_overrides(get_preset("tiny"), train={"steps": 2, "ckpt_every": 2, "val_every": 100})
    t = Trainer(p, tmp_path, device="cpu", log=lambda *a: None)
    t.run()
    size = export_weights(tmp_path / "last.pt", tmp_path / "small.pt")
    assert size < (tmp_path / "last.pt").stat().st_size
    prior = Prior.load(tmp_path / "small.pt")
    for a, b in zip(prior.model.state_dict().values(), t.ema.state_dict().values()):
        assert torch.allclose(a, b.float(), atol=1e-2, rtol=1e-2)  # fp16 storage
    assert prior.window == p.model.frames


def test_init_fine_tunes_from_a_checkpoint_and_rejects_another_model(tmp_path):
    p = with_overrides(get_preset("tiny"), train={"steps": 2, "ckpt_every": 2, "val_every": 100})
    base = Trainer(p, tmp_path / "base", device="cpu", log=lambda *a: None)
    base.run()
    q = with_overrides(p, train={"time_power": 2.0, "lr": 1e-4})   # another train config is fine
    ft = Trainer(q, tmp_path / "ft", device="cpu", init=tmp_path / "base" / "last.pt", log=lambda *a: None)
    assert ft.step == 0
    for a, b in zip(ft.model.state_dict().values(), base.model.state_dict().values()):
        assert torch.equal(a, b)
    assert torch.equal(ft.stats.mean, base.stats.mean)
    other = with_overrides(p, model={"width": p.model.width * 2})
    with pytest.raises(ValueError, match="same model config"):
        Trainer(other, tmp_path / "bad", device="cpu", init=tmp_path / "base" / "last.pt", log=lambda *a: None)

