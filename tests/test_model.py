import torch

from seqprior.model import Denoiser, ModelConfig


def _inputs(B, T, D, K=25, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, T, D, generator=g), torch.rand(B, generator=g), torch.randn(B, T, K, 3, generator=g),
            torch.rand(B, T, K, generator=g), torch.randn(B, T, D, generator=g), torch.ones(B, T, D))


def test_shapes_zero_init_and_finite_gradients():
    cfg = ModelConfig(frames=16, patch=2, width=32, depth=2, heads=2)
    model = Denoiser(cfg)
    x, t, rays, vis, known, mask = _inputs(3, 16, cfg.feature_dim)
    out = model(x, t, rays, vis, known, mask)
    assert out.shape == (3, 16, cfg.feature_dim)
    assert torch.count_nonzero(out) == 0            # adaLN-Zero: the output layer starts at zero
    for p in model.parameters():
        torch.nn.init.normal_(p, std=0.05)
    out = model(x, t, rays, vis, known, mask)
    out.square().mean().backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_shorter_window_and_conditions_matter():
    cfg = ModelConfig(frames=16, patch=2, width=32, depth=2, heads=2)
    torch.manual_seed(0)
    model = Denoiser(cfg)
    for p in model.parameters():
        torch.nn.init.normal_(p, std=0.05)
    x, t, rays, vis, known, mask = _inputs(2, 8, cfg.feature_dim)
    a = model(x, t, rays, vis, known, mask)
    b = model(x, t, rays, vis * 0, known, mask)
    assert a.shape == (2, 8, cfg.feature_dim) and not torch.allclose(a, b)
