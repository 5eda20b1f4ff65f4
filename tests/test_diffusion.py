import torch

from seqprior.diffusion import (alpha_bar, ddim_sample, q_sample, sample_times, training_times, with_cfg,
                                with_inpainting, with_x0_guidance)
from seqprior.model import Denoiser, ModelConfig
from seqprior.windows import blend_windows, split_windows, window_starts


def test_schedule_endpoints_and_monotone():
    t = torch.linspace(0, 1, 101)
    a = alpha_bar(t)
    assert a[0] > 0.999 and a[-1] < 1e-3
    assert (a[1:] <= a[:-1]).all()


def test_ddim_with_oracle_denoiser_returns_data():
    x0 = torch.randn(2, 8, 5, generator=torch.Generator().manual_seed(0))
    oracle = lambda x, t: x0  # noqa: E731
    noise = torch.randn(2, 8, 5)
    out = ddim_sample(oracle, noise, sample_times(10))
    assert torch.allclose(out, x0)
    # forward then exact inversion of one step: eps recovered
    t = torch.full((2,), 0.5)
    xt = q_sample(x0, t, noise)
    a = alpha_bar(t)[:, None, None]
    assert torch.allclose((xt - a.sqrt() * x0) / (1 - a).sqrt(), noise, atol=1e-5)


def test_inpainting_keeps_known_and_sampling_is_deterministic():
    torch.manual_seed(0)
    model = Denoiser(ModelConfig(frames=8, patch=2, width=16, depth=1, heads=2))
    for p in model.parameters():  # non-trivial output
        torch.nn.init.normal_(p, std=0.1)
    known = torch.randn(1, 8, model.cfg.feature_dim)
    mask = torch.zeros_like(known, dtype=torch.bool)
    mask[:, :3] = True
    cond = dict(rays=torch.zeros(1, 8, 25, 3), vis=torch.zeros(1, 8, 25), known=known, known_mask=mask.float())
    den = with_inpainting(model, known, mask)

    def run(seed):
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            return ddim_sample(den, torch.randn(known.shape, generator=g), sample_times(5), cond=cond,
                               eta=0.5, generator=g)
    a, b, c = run(1), run(1), run(2)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(a[mask], known[mask])


def test_cfg_scale_one_is_identity_and_guidance_lowers_loss():
    den = lambda x, t, **c: x * 0.5 + c.get("bias", 0.0)  # noqa: E731
    x, t = torch.ones(1, 4, 3), torch.tensor([0.3])
    assert with_cfg(den, 1.0, {"bias": 0.0}) is den
    g = with_cfg(den, 2.0, {"bias": 0.0})(x, t, bias=1.0)
    assert torch.allclose(g, x * 0.5 + 2.0)
    target = torch.zeros(1, 4, 3)
    loss = lambda x0: (x0 - target).square().sum()  # noqa: E731
    guided = with_x0_guidance(den, loss, scale=0.1)(x, t)
    assert loss(guided) < loss(den(x, t))


def test_windows_split_blend_roundtrip():
    for T in (1, 20, 64, 100, 257):
        starts = window_starts(T, 64, 48)
        assert starts[0] == 0 and (T <= 64 or starts[-1] + 64 == T)
        x = torch.randn(2, T, 7)
        y = blend_windows(split_windows(x, starts, 64), starts, T, 64)
        assert torch.allclose(x, y, atol=1e-6)


def test_training_times_power_shifts_mass_to_high_noise_and_is_seeded():
    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    uniform, biased = training_times(20000, 1.0, g()), training_times(20000, 3.0, g())
    assert ((uniform >= 0) & (uniform < 1)).all() and ((biased >= 0) & (biased <= 1)).all()
    assert abs(float((uniform > 0.9).float().mean()) - 0.1) < 0.01
    assert abs(float((biased > 0.9).float().mean()) - 0.1 ** (1 / 3)) < 0.01   # P(t > .9) = .1^(1/3)
    assert torch.equal(training_times(8, 2.0, g()), training_times(8, 2.0, g()))
