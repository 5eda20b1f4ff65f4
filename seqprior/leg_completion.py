"""Hidden legs completed in 3D from the rest of the reconstructed motion (a leg-completion network).

Where a track's legs are unseen for a span the 2D says nothing about them, and the lifter guesses them
from the 2D of the upper body alone. This network reads the reconstruction itself, in 3D: the upper
body's root-relative joints, the root's velocity and the legs where they are seen (the poses at the
span's borders) over a window of up to ~4 s, in the heading frame of the window's centre, and regresses
the legs. It is trained on mocap alone (the BVH clips' joints with smooth noise standing in for a
reconstruction's errors, random spans of one or both legs hidden), so it needs no cameras. It is four
members trained side by side, each from its own initialisation on its own batches:
their mean is the answer, and their spread says how far to trust it against the pipeline's own legs
(``LegCompletionApply``: inverse-variance weighting with the pipeline's error taken as constant). One
weight for every joint was confidently wrong on some climbing and dance draws; weighting by the
members' spread does better on every held-out CMU case set (docs/rounds.md, 2026-12-25, sixth). With the
hips' keypoints hidden too it made things worse, so it stays out there.
Joints are (T, 22, 3) world or gravity-view positions, Y up.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from .leg_retrieval import LEG_JOINTS, UPPER_JOINTS, heading_frame
from .lifter import TemporalBlock
from .progress import Progress
from .skeleton import JOINT_NAMES, SKELETON
from .windows import blend_windows, split_windows, window_starts

FEATURES = len(UPPER_JOINTS) * 3 + 3 + len(LEG_JOINTS) * 4   # upper body, root velocity, seen legs, mask
PELVIS = JOINT_NAMES.index("pelvis")     # the 2D's hip keypoints ride on it (``keypoint_formats``)


@dataclass(frozen=True)
class LegCompletionConfig:
    width: int = 128
    dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 1)   # receptive field 1 + 2 * sum = 129 frames
    kernel: int = 3
    dropout: float = 0.1
    members: int = 4                 # networks trained side by side from their own initialisations and
                                     # batches: where they disagree the answer is trusted less
                                     # (``LegCompletionApply.spread``)

    def to_dict(self) -> dict:
        return asdict(self)


class LegMember(nn.Module):
    """One member: features (B, T, FEATURES) -> legs (B, T, 6, 3), root-relative, in the features'
    heading frame."""

    def __init__(self, cfg: LegCompletionConfig):
        super().__init__()
        self.embed = nn.Linear(FEATURES, cfg.width)
        self.blocks = nn.Sequential(*[TemporalBlock(cfg.width, cfg.kernel, d, cfg.dropout) for d in cfg.dilations])
        self.norm_out = nn.LayerNorm(cfg.width)
        self.out = nn.Linear(cfg.width, len(LEG_JOINTS) * 3)

    def forward(self, x: Tensor) -> Tensor:
        B, T, _ = x.shape
        h = self.blocks(self.embed(x))                                             # (B, T, C)
        return self.out(self.norm_out(h)).reshape(B, T, len(LEG_JOINTS), 3)


class LegCompleter(nn.Module):
    """features (B, T, FEATURES) from ``completion_features`` -> every member's legs (M, B, T, 6, 3),
    root-relative, in the features' heading frame."""

    def __init__(self, cfg: LegCompletionConfig = LegCompletionConfig()):
        super().__init__()
        self.cfg = cfg
        self.members = nn.ModuleList([LegMember(cfg) for _ in range(cfg.members)])

    def forward(self, x: Tensor) -> Tensor:
        return torch.stack([m(x) for m in self.members])                          # (M, B, T, 6, 3)


def completion_features(joints: Tensor, known: Tensor, fps: float) -> tuple[Tensor, Tensor]:
    """joints (B, T, 22, 3), known (B, T, 6) bool (leg joints seen) -> features (B, T, FEATURES) in the
    heading frame of each window's centre frame, and that frame's rotation R (B, 3, 3): a position p
    there is ``p @ R.mT``. The root's velocity (m/s), not its path: local and bounded."""
    B, T = joints.shape[:2]
    rel = joints - joints[:, :, :1]
    R = heading_frame(rel[:, T // 2])                                              # (B, 3, 3)
    relh = rel @ R.mT[:, None]                                                     # (B, T, 22, 3)
    root = joints[:, :, 0] @ R.mT                                                  # (B, T, 3)
    vel = (root[:, 1:] - root[:, :-1]) * fps
    vel = torch.cat([vel[:, :1], vel], 1) if T > 1 else torch.zeros_like(root)
    k = known.to(joints.dtype)
    legs = relh[:, :, list(LEG_JOINTS)] * k[..., None]
    return torch.cat([relh[:, :, list(UPPER_JOINTS)].flatten(2), vel, legs.flatten(2), k], -1), R


# ------------------------------------------------------------------------------------------- training

@dataclass(frozen=True)
class LegTrainConfig:
    steps: int = 6000
    batch_size: int = 32
    lr: float = 1e-3
    min_lr_ratio: float = 0.05       # cosine decay to lr * this
    warmup: int = 200
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    window: tuple[int, int] = (48, 128)        # frames per batch, drawn per batch
    speed_range: tuple[float, float] = (0.8, 1.25)
    mirror_prob: float = 0.5
    reverse_prob: float = 0.5
    span: tuple[float, float] = (0.15, 0.8)    # hidden span, fraction of the window
    both_legs_prob: float = 0.7                # else one leg
    noise_m: float = 0.025                     # smooth noise on every joint (a reconstruction's error)
    white_noise_m: float = 0.005
    root_noise_m: float = 0.06                 # smooth noise on the root's path
    seen_weight: float = 0.1                   # loss weight of the seen leg joints (hidden: 1)
    fps: float = 30.0
    holdout: tuple[str, ...] = ("01_14", "05_20", "08_11", "09_12")   # BVH stems left out (validation)
    ckpt_every: int = 500
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def _smooth_noise(shape: tuple, sigma: float, g: torch.Generator, knots: int = 8) -> Tensor:
    """(B, T, ...) Gaussian noise varying smoothly over about T / knots frames."""
    B, T = shape[:2]
    n = torch.randn(B, knots + 1, *shape[2:], generator=g) * sigma
    t = torch.linspace(0, knots, T)
    lo = t.floor().long().clamp(max=knots - 1)
    w = (t - lo).reshape(1, T, *([1] * (len(shape) - 2)))
    return n[:, lo] * (1 - w) + n[:, lo + 1] * w


def _draw_window(seqs: list[Tensor], W: int, tc: LegTrainConfig, g: torch.Generator) -> Tensor:
    """One training window (W, 22, 3): a random clip, start and speed, maybe mirrored or reversed."""
    u = lambda: float(torch.rand(1, generator=g))  # noqa: E731
    while True:
        s = seqs[int(torch.randint(len(seqs), (1,), generator=g))]
        speed = tc.speed_range[0] + (tc.speed_range[1] - tc.speed_range[0]) * u()
        span = (W - 1) * speed
        if s.shape[0] >= span + 2:
            break
    t = u() * (s.shape[0] - 1 - span) + speed * torch.arange(W, dtype=torch.float64)
    lo = t.floor().long().clamp(max=s.shape[0] - 2)
    w = (t - lo).to(s.dtype)[:, None, None]
    p = s[lo] * (1 - w) + s[lo + 1] * w
    if u() < tc.mirror_prob:
        p = p[:, list(SKELETON.mirror)] * p.new_tensor([-1.0, 1.0, 1.0])
    return p.flip(0) if u() < tc.reverse_prob else p


def _hidden_spans(B: int, W: int, tc: LegTrainConfig, g: torch.Generator) -> Tensor:
    """(B, W, 6) bool, False over one span of one or both legs per window."""
    known = torch.ones(B, W, len(LEG_JOINTS), dtype=torch.bool)
    left = torch.tensor(["left" in JOINT_NAMES[j] for j in LEG_JOINTS])
    for b in range(B):
        n = int(W * (tc.span[0] + (tc.span[1] - tc.span[0]) * float(torch.rand(1, generator=g))))
        a = int(torch.randint(0, W - n + 1, (1,), generator=g))
        u = float(torch.rand(1, generator=g))
        cols = torch.ones_like(left) if u < tc.both_legs_prob else left if u < (1 + tc.both_legs_prob) / 2 else ~left
        known[b, a:a + n] &= ~cols
    return known


def training_batch(seqs: list[Tensor], tc: LegTrainConfig, g: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
    """Features (B, W, FEATURES) of noisy windows, their true legs (B, W, 6, 3) in the features' heading
    frame, the seen mask (B, W, 6)."""
    W = int(torch.randint(tc.window[0], tc.window[1] + 1, (1,), generator=g))
    W = min(W, int((max(s.shape[0] for s in seqs) - 2) / tc.speed_range[1]) + 1)   # the longest clip fits
    pos = torch.stack([_draw_window(seqs, W, tc, g) for _ in range(tc.batch_size)])   # (B, W, 22, 3)
    known = _hidden_spans(tc.batch_size, W, tc, g)
    noisy = pos + _smooth_noise(pos.shape, tc.noise_m, g) + tc.white_noise_m * torch.randn(pos.shape, generator=g)
    noisy[:, :, 0] = pos[:, :, 0] + _smooth_noise(pos[:, :, 0].shape, tc.root_noise_m, g)
    x, R = completion_features(noisy, known, tc.fps)
    legs = ((pos - pos[:, :, :1]) @ R.mT[:, None])[:, :, list(LEG_JOINTS)]
    return x, legs, known


def bvh_joint_sequences(bvh_dir: str | Path, tc: LegTrainConfig) -> tuple[list[Tensor], list[Tensor]]:
    """World joints (T, 22, 3) of every BVH clip below ``bvh_dir`` at ``tc.fps``: (training, held out)."""
    from .data import load_clips
    clips = load_clips(str(bvh_dir), tc.fps)
    joints = {k: m.fk()[0][0].float() for k, (m, _) in clips.items()}
    return [v for k, v in joints.items() if k not in tc.holdout], [v for k, v in joints.items() if k in tc.holdout]


@torch.no_grad()
def validate_leg_completer(net: LegCompleter, seqs: list[Tensor], tc: LegTrainConfig, batches: int = 8,
                           seed: int = 987654) -> float:
    """Mean error (mm) of the members' mean on the hidden leg joints, root-relative, on windows of
    ``seqs`` drawn with a fixed seed (the same windows every time)."""
    g, errs = torch.Generator().manual_seed(seed), []
    was = net.training
    net.eval()
    for _ in range(batches):
        x, legs, known = training_batch(seqs, tc, g)
        errs.append((net(x).mean(0) - legs).norm(dim=-1)[~known].mean())
    net.train(was)
    return float(torch.stack(errs).mean()) * 1000


def _as_lists(config: dict) -> dict:
    """A config dict as JSON has it (tuples as lists), so that a stored and a fresh one compare."""
    return json.loads(json.dumps(config))


def completion_loss(pred: Tensor, legs: Tensor, known: Tensor, seen_weight: float) -> Tensor:
    """Weighted mean L2 distance (metres) of the legs, the hidden joints at weight 1. (B, T, 6, 3)."""
    w = torch.where(known, seen_weight, 1.0)
    return ((pred - legs).norm(dim=-1) * w).sum() / w.sum()


def _member_step(member: LegMember, seqs: list[Tensor], tc: LegTrainConfig, g: torch.Generator) -> float:
    """One member's gradients on its own batch (the members see different windows), clipped on their
    own; returns its loss (metres)."""
    x, legs, known = training_batch(seqs, tc, g)
    loss = completion_loss(member(x), legs, known, tc.seen_weight)
    loss.backward()
    nn.utils.clip_grad_norm_(member.parameters(), tc.grad_clip)
    return float(loss.detach())


def train_leg_completer(seqs: list[Tensor], out_dir: str | Path, tc: LegTrainConfig = LegTrainConfig(),
                        cfg: LegCompletionConfig = LegCompletionConfig(), resume: bool = False,
                        log=print, stop_at: int | None = None, val_seqs: list[Tensor] | None = None) -> LegCompleter:
    """Train on joint sequences (each (T, 22, 3)) to ``tc.steps``, checkpointing to ``out_dir/last.pt``
    (``resume``: from there; another config but the steps is a ValueError) with ``out_dir/config.json`` and, given ``val_seqs``, logging ``validate_leg_completer`` on them at each
    checkpoint; ``stop_at`` stops early, as a kill would (for tests)."""
    from .checkpoint import load_checkpoint, save_checkpoint
    from .lifter_training import lifter_lr         # the same warm-up and cosine schedule
    from .training import _without_steps
    out = Path(out_dir)
    torch.manual_seed(tc.seed)
    net = LegCompleter(cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    g, step = torch.Generator().manual_seed(tc.seed), 0
    config = {"legs": cfg.to_dict(), "train": tc.to_dict()}
    if resume and (out / "last.pt").exists():
        ck = load_checkpoint(out / "last.pt")
        if _without_steps(_as_lists(ck["config"])) != _without_steps(_as_lists(config)):
            raise ValueError(f"{out / 'last.pt'}: --resume with a different leg-completion config (only steps may change)")
        net.load_state_dict(ck["legs"]["weights"])
        opt.load_state_dict(ck["optimizer"])
        g.set_state(ck["rng"])
        step = int(ck["step"])
        log(f"resumed from {out / 'last.pt'} at step {step}")
    save = lambda: save_checkpoint(out / "last.pt", {  # noqa: E731
        "config": config, "step": step, "optimizer": opt.state_dict(),
        "legs": {"config": cfg.to_dict(), "weights": net.state_dict()}, "rng": g.get_state()})
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(config, indent=1))    # after the resume check: never another run's
    with Progress(tc.steps, "legs", start=step) as bar:
        while step < min(tc.steps, stop_at or tc.steps):
            t0 = time.time()
            for group in opt.param_groups:
                group["lr"] = lifter_lr(step, tc)
            opt.zero_grad(set_to_none=True)
            loss = sum(_member_step(member, seqs, tc, g) for member in net.members) / len(net.members)
            opt.step()
            step += 1
            bar.update(1, loss_mm=loss * 1000, s_per_step=time.time() - t0)
            if step % tc.ckpt_every == 0 or step == tc.steps or step == stop_at:
                save()
                if val_seqs:
                    log(f"step {step}: val_hidden_mm {validate_leg_completer(net, val_seqs, tc):.1f}")
    return net.eval()


def load_leg_completer(entry: dict, where) -> LegCompleter:
    """A network from its checkpoint entry ``{"config": dict, "weights": state dict}``."""
    from .checkpoint import load_component
    return load_component(entry, LegCompleter, LegCompletionConfig, where, "leg-completion").eval().requires_grad_(False)


# ------------------------------------------------------------------------------------------- inference

@dataclass(frozen=True)
class LegCompletionApply:
    weight: float = 0.7              # how far the unseen leg joints move to the members' mean where they
                                     # agree (``ReconstructConfig.leg_completion`` says why)
    spread: float = 0.06             # metres: where the members' spread about their mean is this, half as far
    min_run: int = 8                 # only runs of at least this many frames with a leg joint unseen
    window: int = 128                # frames per window (the receptive field), overlapping by a quarter


def moving_legs(seen: Tensor, min_run: int) -> Tensor:
    """(T, 22) visibility -> (T, 6) bool: the leg joints to complete, those in unseen runs of ``min_run``
    frames or more where the upper body and the hips' keypoints are seen."""
    from .unseen_spans import run_lengths
    unseen = seen[:, list(LEG_JOINTS)] <= 0.5                                       # (T, 6)
    move = unseen & (run_lengths(unseen.T).T >= min_run)
    # its input stands on the hips (their heading, the root's path): with the hips' keypoints unseen as
    # well (hidden with the legs) it made the held-out cases worse, 86.7 -> 89.0 mm (docs/rounds.md)
    return move & ((seen[:, list(UPPER_JOINTS)].mean(-1) > 0.5) & (seen[:, PELVIS] > 0.5))[:, None]


@torch.no_grad()
def member_legs(net: LegCompleter, joints: Tensor, known: Tensor, fps: float, window: int) -> tuple[Tensor, Tensor]:
    """One track's joints (T, 22, 3) and the leg joints seen (T, 6) -> the members' mean legs (T, 6, 3),
    root-relative in the joints' frame, and the members' RMS distance from it (T, 6), over windows of
    ``window`` frames overlapping by a quarter."""
    T = joints.shape[0]
    W = min(window, T)
    starts = window_starts(T, W, max(1, round(W * 0.75)))
    x, R = completion_features(split_windows(joints[None].float(), starts, W),
                               split_windows(known[None], starts, W), fps)          # (N, W, F), (N, 3, 3)
    dev = next(net.parameters()).device                        # the network may sit elsewhere than the motion
    pred = net(x.to(dev)).to(x) @ R[None, :, None]                                 # (M, N, W, 6, 3)
    mean = pred.mean(0)
    spread = (pred - mean).square().sum(-1).mean(0).sqrt()                         # (N, W, 6)
    return (blend_windows(mean.flatten(2), starts, T, W)[0].unflatten(-1, (len(LEG_JOINTS), 3)),
            blend_windows(spread, starts, T, W)[0])


def completed_legs(net: LegCompleter, joints: Tensor, seen: Tensor, fps: float,
                   cfg: LegCompletionApply = LegCompletionApply()) -> Tensor:
    """One track's joints (T, 22, 3) with the leg joints of ``moving_legs`` (``seen`` (T, 22)) moved
    towards the members' mean, ``cfg.weight / (1 + (spread / cfg.spread)^2)`` of the way (inverse-variance
    weighting with the pipeline's own error taken as constant); the other joints unchanged."""
    move = moving_legs(seen, cfg.min_run)
    if not move.any():
        return joints
    legs = list(LEG_JOINTS)
    mean, spread = member_legs(net, joints, seen[:, legs] > 0.5, fps, cfg.window)
    w = (cfg.weight / (1 + (spread / cfg.spread).square())).to(joints)             # (T, 6)
    goal = joints[:, :1] + mean.to(joints)
    out = joints.clone()
    out[:, legs] = torch.where(move[..., None], joints[:, legs] + w[..., None] * (goal - joints[:, legs]), joints[:, legs])
    return out
