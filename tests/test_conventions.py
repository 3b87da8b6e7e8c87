"""Conventions that hold the same way in every module: dtypes promoted, devices and broadcast
mismatches rejected with a ValueError naming both sides, parameters kept as parameters, and no
method that shadows torch.nn.Module's."""

import inspect
import math

import pytest
import torch
from torch import nn

import torchbr as br
import torchbr.estimation
import torchbr.policies
import torchbr.systems

F64 = torch.float64


def test_modules_compute_in_the_dtype_of_their_inputs(paper):
    policy = br.LQBR(paper.problem, paper.prior, torch.tensor([10.0, math.inf], dtype=F64))
    x32 = torch.zeros(4, 1, 6, dtype=torch.float32)
    u = policy(x32, 0, generator=torch.Generator().manual_seed(0))
    assert u.dtype == torch.float32 and u.shape == (4, 2, 2)
    assert paper.problem.dynamics(x32, u).dtype == torch.float32
    assert br.LQR(paper.problem)(x32, 3).dtype == torch.float32
    assert policy(x32.double(), 0).dtype == F64 and paper.problem.dynamics(x32, u.double()).dtype == F64


def test_a_device_mismatch_is_a_value_error_naming_the_argument(paper):
    with pytest.raises(ValueError, match="x_hat: on device meta"):
        br.LQR(paper.problem)(torch.zeros(6, device="meta"), 0)


def test_beta_sigma2_and_estimate_mismatches_are_value_errors_naming_both_shapes(paper):
    policy = br.LQBR(paper.problem, paper.prior, torch.tensor([1.0, 10.0, 100.0], dtype=F64))
    error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0, 9.0], dtype=F64), paper.error_scale)
    with pytest.raises(ValueError, match=r"policy \(3,\), error \(4,\)"):
        br.simulate(paper.problem, policy, torch.zeros(5, 6, dtype=F64), error)
    with pytest.raises(ValueError, match=r"policy \(3,\), error \(4,\)"):
        br.expected_cost(paper.problem, policy, paper.x0, error)
    with pytest.raises(ValueError, match=r"x_hat \(2,\), policy \(3,\)"):
        policy(torch.zeros(2, 6, dtype=F64), 0)
    sampler = br.ImportanceSampling(
        paper.problem, paper.prior, torch.tensor([1.0, 10.0, 100.0], dtype=F64), num_samples=8
    )
    with pytest.raises(ValueError, match=r"x_hat \(2,\), beta \(3,\)"):
        sampler(torch.zeros(2, 6, dtype=F64), 0)


def test_learnable_weights_stay_parameters_with_gradients(paper):
    R = nn.Parameter(0.01 * torch.eye(2, dtype=F64))
    cost = br.QuadraticCost(0.1 * torch.eye(6, dtype=F64), R, 10 * torch.eye(6, dtype=F64))
    assert [name for name, _ in cost.named_parameters()] == ["R"]
    problem = br.Problem(paper.problem.dynamics, cost, 12)
    J = br.expected_cost(
        problem, br.LQBR(problem, paper.prior, 100.0), paper.x0, br.GaussianError(1.0, paper.error_scale)
    )
    J.backward()
    assert R.grad is not None and bool(torch.isfinite(R.grad).all()) and float(R.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="R: a parameter must have the cost's dtype"):
        br.QuadraticCost(torch.eye(2, dtype=F64), nn.Parameter(torch.eye(2)), torch.eye(2, dtype=F64))


def test_no_module_method_shadows_torch_nn_module():
    reserved = {name for name in dir(nn.Module) if not name.startswith("_")} - {"forward", "extra_repr"}
    modules = (br, torchbr.estimation, torchbr.policies, torchbr.systems)
    classes = {c for m in modules for _, c in inspect.getmembers(m, inspect.isclass) if issubclass(c, nn.Module)}
    assert len(classes) > 8
    clashes = {c.__name__: sorted(reserved & set(vars(c))) for c in classes if reserved & set(vars(c))}
    assert not clashes, clashes
