"""Physical plausibility figures of a motion batch (ground at y = 0)."""
from __future__ import annotations

import torch

from ..motion import Motion
from ..skeleton import SKELETON, scaled_offsets
from .anatomy import joint_limit_violations


def measure_plausibility(motion: Motion) -> dict[str, float]:
    """Figures over a batch (B, T): foot_slide (mean horizontal speed, m/s, of contact joints over frame
    pairs in contact both frames) and foot_slide_p99; contact_height (m, worst distance of a contact joint
    from its flat-foot height); penetration (m, worst depth of a foot joint below its sole height);
    body_penetration (m, any joint below y = 0); max_speed (m/s) and max_accel (m/s^2) over all joints;
    limit_violations (fraction of limited joint-frames outside human limits); contact_fraction (frames
    with any foot contact)."""
    pos = motion.fk()[0]                                                 # (B, T, J, 3)
    fps = motion.fps
    feet = list(SKELETON.contact_joints)
    p = pos[:, :, feet]                                                  # (B, T, 4, 3)
    on = motion.contacts > 0.5                                           # (B, T, 4)
    both = on[:, 1:] & on[:, :-1]
    speed = (p[:, 1:] - p[:, :-1])[..., [0, 2]].norm(dim=-1) * fps
    slide = speed[both]
    off = scaled_offsets(motion.scales)                                  # flat: foot joint at sole height,
    ankle_h = SKELETON.sole_height - off[:, feet[1::2], 1]      # the ankle above it
    flat = torch.stack([ankle_h[:, 0], torch.full_like(ankle_h[:, 0], SKELETON.sole_height),
                        ankle_h[:, 1], torch.full_like(ankle_h[:, 0], SKELETON.sole_height)], -1)
    height_err = (p[..., 1] - flat[:, None])[on].abs()
    vel = (pos[:, 1:] - pos[:, :-1]) * fps
    acc = (vel[:, 1:] - vel[:, :-1]) * fps
    zero = torch.zeros(())
    return {
        "foot_slide": float(slide.mean()) if slide.numel() else 0.0,
        "foot_slide_p99": float(torch.quantile(slide, 0.99)) if slide.numel() else 0.0,
        "contact_height": float(height_err.max()) if height_err.numel() else 0.0,
        "penetration": float(torch.maximum(SKELETON.sole_height - p[..., 1].min(), zero)),
        "body_penetration": float(torch.maximum(-pos[..., 1].min(), zero)),
        "max_speed": float(vel.norm(dim=-1).max()),
        "max_accel": float(acc.norm(dim=-1).max()),
        "limit_violations": float(joint_limit_violations(motion.rot).float().mean()),
        "contact_fraction": float(on.any(-1).float().mean()),
    }
