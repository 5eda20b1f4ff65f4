"""Accuracy and plausibility metrics, pure numpy (float64).

Joint arrays are (T, J, 3) in metres, Y up. Errors are reported in millimetres, speeds in m/s,
as the function names say. Predictions may be in another frame than the ground truth: the
``pa``/``wa`` metrics align them by similarity transforms (Umeyama 1991) first.
"""
from __future__ import annotations

import numpy as np
import torch

from .ground import foot_contacts


def _np(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def similarity_procrustes(X, Y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares similarity taking X onto Y: ``Y ~ s R X + t`` (Umeyama).
    X, Y: (..., N, 3) -> s (...,), R (..., 3, 3), t (..., 3)."""
    X, Y = _np(X), _np(Y)
    mx, my = X.mean(-2, keepdims=True), Y.mean(-2, keepdims=True)
    Xc, Yc = X - mx, Y - my
    cov = np.swapaxes(Yc, -1, -2) @ Xc / X.shape[-2]                           # (..., 3, 3)
    U, D, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))                         # reflection fix
    S = np.ones_like(D)
    S[..., -1] = np.where(d == 0, 1.0, d)
    R = U @ (S[..., :, None] * Vt)
    var = (Xc ** 2).sum(-1).mean(-1)
    s = (D * S).sum(-1) / np.maximum(var, 1e-12)
    t = my[..., 0, :] - s[..., None] * (R @ mx[..., 0, :, None])[..., 0]
    return s, R, t


def apply_similarity(X, s, R, t) -> np.ndarray:
    """(..., N, 3) -> s R X + t with s (...,), R (..., 3, 3), t (..., 3)."""
    X = _np(X)
    return s[..., None, None] * (X @ np.swapaxes(R, -1, -2)) + t[..., None, :]


def pa_errors(pred, gt) -> np.ndarray:
    """Per-joint errors (T, J) in metres after a separate similarity alignment per frame."""
    pred, gt = _np(pred), _np(gt)
    return np.linalg.norm(apply_similarity(pred, *similarity_procrustes(pred, gt)) - gt, axis=-1)


def wa_align(pred, gt) -> np.ndarray:
    """pred (T, J, 3) moved by the one similarity that best fits the whole clip onto gt."""
    pred, gt = _np(pred), _np(gt)
    T, J, _ = pred.shape
    s, R, t = similarity_procrustes(pred.reshape(T * J, 3), gt.reshape(T * J, 3))
    return apply_similarity(pred, s, R, t)


def mpjpe(pred, gt) -> float:
    """Mean per-joint error in mm with no alignment. (T, J, 3) x2 -> float."""
    return float(np.linalg.norm(_np(pred) - _np(gt), axis=-1).mean() * 1000)


def pa_mpjpe(pred, gt) -> float:
    """Mean per-joint error in mm after per-frame similarity alignment. (T, J, 3) x2 -> float."""
    return float(pa_errors(pred, gt).mean() * 1000)


def wa_mpjpe(pred, gt) -> float:
    """Mean per-joint error in mm after one similarity alignment for the whole clip."""
    return float(np.linalg.norm(wa_align(pred, gt) - _np(gt), axis=-1).mean() * 1000)


def mpjpe_on(pred, gt, mask) -> float:
    """Mean error in mm over the joints where mask (T, J) is True, after the per-frame alignment
    computed on ALL joints (so hidden joints cannot pull the alignment). NaN if the mask is empty."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return float("nan")
    return float(pa_errors(pred, gt)[mask].mean() * 1000)


def accel_error(pred, gt) -> float:
    """Mean norm of the difference of second differences, mm / frame^2, on the whole-clip aligned
    prediction (so a global similarity does not count). (T, J, 3) x2 -> float; NaN if T < 3."""
    pred, gt = _np(pred), _np(gt)
    if pred.shape[0] < 3:
        return float("nan")
    acc = lambda x: x[2:] - 2 * x[1:-1] + x[:-2]  # noqa: E731
    return float(np.linalg.norm(acc(wa_align(pred, gt)) - acc(gt), axis=-1).mean() * 1000)


def contacts_from_height(feet, fps: float) -> np.ndarray:
    """(T, 4, 3) foot joints, Y up -> (T, 4) bool contacts from height above each joint's low
    quantile and horizontal speed (see ``ground.foot_contacts``)."""
    return foot_contacts(torch.from_numpy(_np(feet))[None], fps)[0].numpy() > 0.5


def foot_skating(feet, fps: float, contacts=None) -> float:
    """Mean horizontal speed (m/s) of the foot joints while in contact. feet: (T, 4, 3) Y up;
    contacts: (T, 4) bool (e.g. from the ground truth) or None to take them from ``feet``'s own
    height. NaN when there is no contact or T < 2."""
    feet = _np(feet)
    if feet.shape[0] < 2:
        return float("nan")
    on = contacts_from_height(feet, fps) if contacts is None else np.asarray(contacts, dtype=bool)
    v = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=0), axis=-1) * fps    # (T-1, 4)
    both = on[1:] & on[:-1]                                                   # in contact across the step
    return float(v[both].mean()) if both.any() else float("nan")


def ground_penetration(feet, clearance=0.0) -> float:
    """Mean depth in mm of the foot joints below their resting height above the ground y = 0.
    feet: (T, 4, 3); clearance: scalar or (4,) height of each joint standing flat."""
    feet = _np(feet)
    return float(np.maximum(_np(clearance) - feet[..., 1], 0.0).mean() * 1000)
