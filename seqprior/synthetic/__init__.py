"""Procedural synthetic human motion on the 22-joint skeleton: walking, running, side and backward
steps, turning, sitting, squatting, crouching, jumping, reaching, waving, pointing, punching, kicking,
picking up, idling, and smooth transitions between two of them, with planted feet that do not slide
and never go through the ground.

    motion, labels = generate(256, SyntheticConfig(), torch.Generator().manual_seed(0))
    stats = measure_plausibility(motion)

``python -m seqprior.synthetic --out sheet.png`` draws a contact sheet of generated windows.
"""
from .actions import ACTIONS
from .anatomy import elbow_flexion, hip_flexion, knee_flexion, spine_rotation
from .compose import SyntheticConfig, SyntheticError, generate, sample_scales
from .measure import measure_plausibility

__all__ = ["ACTIONS", "SyntheticConfig", "SyntheticError", "generate", "sample_scales", "measure_plausibility",
           "hip_flexion", "knee_flexion", "elbow_flexion", "spine_rotation"]
