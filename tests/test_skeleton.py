"""Skeleton definition, forward kinematics, bone scales, mirroring, the motion feature layout."""
import torch

from seqprior.motion import FEATURE_DIM, Motion, feature_joint_mask, pack_features, unpack_features
from seqprior.rotations import axis_angle_to_matrix, quaternion_to_matrix
from seqprior.skeleton import (JOINT_NAMES, NUM_JOINTS, PARENTS, SKELETON, forward_kinematics, global_to_local,
                               mirror_rotations, rest_joints, scaled_offsets)

G = torch.Generator().manual_seed(0)


def random_local(*shape):
    return quaternion_to_matrix(torch.randn(*shape, NUM_JOINTS, 4, generator=G, dtype=torch.float64))


def test_definition_matches_design():
    assert NUM_JOINTS == 22 and JOINT_NAMES[0] == "pelvis" and JOINT_NAMES[21] == "right_wrist"
    assert PARENTS[:4] == (-1, 0, 0, 0) and PARENTS[15] == 12 and PARENTS[20] == 18
    assert all(PARENTS[j] < j for j in range(1, NUM_JOINTS))
    y = rest_joints()[:, 1]
    height = float(y.max() - y.min()) + SKELETON.sole_height + SKELETON.head_top
    assert 1.6 < height < 1.8                                      # an average adult


def test_fk_preserves_bone_lengths_and_is_rigid():
    off = scaled_offsets(torch.tensor([1.1, 0.9, 1.05, 1.2], dtype=torch.float64))
    local = random_local(5)
    root = torch.randn(5, 3, generator=G, dtype=torch.float64)
    pos, glob = forward_kinematics(root, local, off)
    for j in range(1, NUM_JOINTS):
        assert torch.allclose((pos[:, j] - pos[:, PARENTS[j]]).norm(dim=-1), off[j].norm().expand(5), atol=1e-12)
    # a global rotation of the root rotates the whole body about the root
    Rg = axis_angle_to_matrix(torch.tensor([0.2, 1.0, -0.3], dtype=torch.float64))
    local2 = local.clone()
    local2[:, 0] = Rg @ local[:, 0]
    pos2, _ = forward_kinematics(root, local2, off)
    assert torch.allclose(pos2 - root[:, None], (Rg @ (pos - root[:, None])[..., None])[..., 0], atol=1e-12)
    assert torch.allclose(global_to_local(glob), local, atol=1e-12)


def test_fk_gradients_are_finite():
    local = random_local(2).requires_grad_(True)
    pos, _ = forward_kinematics(torch.zeros(2, 3, dtype=torch.float64), local, scaled_offsets(None, dtype=torch.float64))
    pos.square().sum().backward()
    assert torch.isfinite(local.grad).all()


def test_scale_groups():
    s = torch.tensor([1.0, 1.0, 1.5, 1.0])
    off = scaled_offsets(s)
    base = scaled_offsets(None)
    arms = [j for j in range(NUM_JOINTS) if SKELETON.scale_groups[SKELETON.joint_group[j]] == "arms"]
    assert torch.allclose(off[arms], base[arms] * 1.5)
    others = [j for j in range(NUM_JOINTS) if j not in arms]
    assert torch.allclose(off[others], base[others])


def test_mirror_twice_is_identity_and_mirrors_positions():
    local = random_local(3)
    assert torch.allclose(mirror_rotations(mirror_rotations(local)), local, atol=1e-12)
    off = scaled_offsets(None, dtype=torch.float64)
    pos, _ = forward_kinematics(torch.zeros(3, 3, dtype=torch.float64), local, off)
    mpos, _ = forward_kinematics(torch.zeros(3, 3, dtype=torch.float64), mirror_rotations(local), off)
    flipped = pos[:, list(SKELETON.mirror)] * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    assert torch.allclose(mpos, flipped, atol=1e-9)


def test_feature_layout_roundtrip():
    B, T = 2, 7
    root = torch.randn(B, T, 3, dtype=torch.float64)
    rot = random_local(B, T)
    contacts = torch.rand(B, T, 4, dtype=torch.float64)
    x = pack_features(root, rot, contacts)
    assert x.shape == (B, T, FEATURE_DIM) == (B, T, 139)
    r, R, c = unpack_features(x)
    assert torch.allclose(r, root) and torch.allclose(R, rot, atol=1e-12) and torch.allclose(c, contacts)
    m = Motion(root, rot, contacts)
    assert m.joint_positions().shape == (B, T, 22, 3) and m[0].joint_positions().shape == (T, 22, 3)


def test_feature_joint_mask():
    mask = torch.zeros(NUM_JOINTS, dtype=torch.bool)
    mask[0] = True
    fm = feature_joint_mask(mask)
    assert fm.shape == (FEATURE_DIM,) and int(fm.sum()) == 3 + 6
