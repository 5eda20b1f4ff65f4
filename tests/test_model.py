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


def test_ray_features_separate_pose_from_position_and_size():
    from seqprior.model import ray_features
    g = torch.Generator().manual_seed(0)
    ab = torch.randn(1, 4, 25, 2, generator=g) * 0.05
    vis = (torch.rand(1, 4, 25, generator=g) > 0.3).float()

    def rays(plane):
        return torch.nn.functional.normalize(torch.cat([plane, torch.ones_like(plane[..., :1])], -1), dim=-1)
    base = ray_features(rays(ab), vis)
    moved = ray_features(rays(ab * 0.5 + torch.tensor([0.1, -0.05])), vis)   # further away, elsewhere
    K = 25
    assert torch.allclose(base[..., :3 * K], moved[..., :3 * K], atol=1e-4)   # same normalised pose
    assert torch.allclose(moved[..., -2] - base[..., -2], torch.full((1, 4), torch.log(torch.tensor(0.5))), atol=1e-4)
    empty = ray_features(rays(ab), torch.zeros_like(vis))
    assert torch.count_nonzero(empty) == 0
