import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dhagrasp_warp.rotation import (
    axis_angle_to_matrix,
    euler_sxyz_to_matrix,
    matrix_to_euler_sxyz,
    matrix_to_quat,
    matrix_to_rot6d,
    quat_to_matrix,
    rot6d_to_matrix,
)

D = torch.float64


def random_rotations(n, seed=0):
    return torch.tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=D)


def test_rot6d_is_first_two_columns():
    R = random_rotations(50)
    x = matrix_to_rot6d(R)
    assert torch.equal(x[:, :3], R[:, :, 0])
    assert torch.equal(x[:, 3:], R[:, :, 1])
    torch.testing.assert_close(rot6d_to_matrix(x), R, atol=1e-12, rtol=0)


def test_rot6d_gram_schmidt_of_arbitrary_vectors():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(200, 6, generator=g, dtype=D) * 3.0
    R = rot6d_to_matrix(x)
    eye = torch.eye(3, dtype=D).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(200, dtype=D), atol=1e-12, rtol=0)
    # Zhou et al.: the first column is a1 normalised, the second lies in span(a1, a2)
    torch.testing.assert_close(R[:, :, 0], x[:, :3] / x[:, :3].norm(dim=1, keepdim=True))
    a2 = x[:, 3:]
    b2 = R[:, :, 1]
    assert ((a2 * b2).sum(1) > 0).all()  # same side of a1 as a2
    resid = a2 - (a2 * R[:, :, 0]).sum(1, keepdim=True) * R[:, :, 0] - (a2 * b2).sum(1, keepdim=True) * b2
    assert resid.abs().max() < 1e-10
    # batched over extra leading dims
    assert rot6d_to_matrix(x.reshape(10, 20, 6)).shape == (10, 20, 3, 3)


def test_euler_sxyz_matches_scipy_extrinsic_xyz():
    g = np.random.default_rng(2)
    e = g.uniform(-math.pi, math.pi, size=(100, 3))
    e[:, 1] = g.uniform(-math.pi / 2, math.pi / 2, size=100)
    ref = Rotation.from_euler("xyz", e).as_matrix()  # scipy lower case = extrinsic = 'sxyz'
    R = euler_sxyz_to_matrix(torch.tensor(e, dtype=D))
    np.testing.assert_allclose(R.numpy(), ref, atol=1e-12)
    # and the explicit product Rz(c) Ry(b) Rx(a)
    ex, ey, ez = (torch.tensor(v, dtype=D) for v in np.eye(3))
    a, b, c = (torch.tensor(e[:, i], dtype=D) for i in range(3))
    prod = axis_angle_to_matrix(ez.expand(100, 3), c) @ axis_angle_to_matrix(ey.expand(100, 3), b) @ \
        axis_angle_to_matrix(ex.expand(100, 3), a)
    torch.testing.assert_close(R, prod, atol=1e-12, rtol=0)


def test_euler_round_trips():
    g = np.random.default_rng(3)
    e = np.stack([g.uniform(-3.1, 3.1, 300), g.uniform(-1.5, 1.5, 300), g.uniform(-3.1, 3.1, 300)], 1)
    et = torch.tensor(e, dtype=D)
    back = matrix_to_euler_sxyz(euler_sxyz_to_matrix(et))
    torch.testing.assert_close(back, et, atol=1e-10, rtol=0)
    R = random_rotations(300, seed=4)
    torch.testing.assert_close(euler_sxyz_to_matrix(matrix_to_euler_sxyz(R)), R, atol=1e-10, rtol=0)
    # same angles as scipy for generic matrices (transforms3d's branch choices)
    np.testing.assert_allclose(matrix_to_euler_sxyz(R).numpy(), Rotation.from_matrix(R.numpy()).as_euler("xyz"),
                               atol=1e-9)


def test_euler_gimbal_lock():
    e = torch.tensor([[0.3, math.pi / 2, 0.0], [-0.7, -math.pi / 2, 0.0], [0.2, math.pi / 2, 0.9]], dtype=D)
    R = euler_sxyz_to_matrix(e)
    back = matrix_to_euler_sxyz(R)
    torch.testing.assert_close(euler_sxyz_to_matrix(back), R, atol=1e-9, rtol=0)


def test_quaternions():
    R = random_rotations(100, seed=5)
    q = matrix_to_quat(R)
    assert (q[:, 0] >= 0).all()
    torch.testing.assert_close(quat_to_matrix(q), R, atol=1e-12, rtol=0)
    ref = Rotation.from_matrix(R.numpy()).as_quat()[:, [3, 0, 1, 2]]  # scipy is x y z w
    ref = ref * np.sign(ref[:, :1])
    np.testing.assert_allclose(q.numpy(), ref, atol=1e-12)


def test_known_values():
    R = euler_sxyz_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=D))
    torch.testing.assert_close(R @ torch.tensor([1.0, 0, 0], dtype=D), torch.tensor([0.0, 1, 0], dtype=D),
                               atol=1e-15, rtol=0)
    R = euler_sxyz_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=D))
    torch.testing.assert_close(R @ torch.tensor([0.0, 1, 0], dtype=D), torch.tensor([0.0, 0, 1], dtype=D),
                               atol=1e-15, rtol=0)


def test_gradients_rot6d_and_euler():
    g = torch.Generator().manual_seed(6)
    x = torch.randn(4, 6, generator=g, dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(rot6d_to_matrix, (x,))
    e = torch.tensor([[0.3, -0.4, 1.2], [2.0, 1.0, -2.5]], dtype=D, requires_grad=True)
    assert torch.autograd.gradcheck(euler_sxyz_to_matrix, (e,))
    R = euler_sxyz_to_matrix(e.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(matrix_to_euler_sxyz, (R,))


def test_shape_errors():
    with pytest.raises(ValueError):
        rot6d_to_matrix(torch.zeros(3, 5))
    with pytest.raises(ValueError):
        matrix_to_euler_sxyz(torch.zeros(3, 3, 2))
