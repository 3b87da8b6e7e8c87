"""One backend idiom (torchbr.backends): what "auto" picks, what an explicit backend that cannot
serve says, and the fallback, with one warning, when "auto"'s pick fails to build; the compiled
importance sampler compiles one graph for a whole closed loop."""

import math
import warnings

import pytest
import torch
from conftest import needs_compiler
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr import backends

F64 = torch.float64


class Fast(backends.Engine):
    name, serves = "fast", "even sizes"

    @classmethod
    def unsupported(cls, request):
        return None if request % 2 == 0 else f"the size is {request}"

    @classmethod
    def preferred(cls, request):
        return request > 10


class Slow(backends.Engine):
    name, serves = "slow", "any size"

    @classmethod
    def unsupported(cls, request):
        return None


TABLE = {"fast": Fast, "slow": Slow}


def test_auto_picks_the_first_engine_that_serves_and_is_preferred():
    assert backends.choose(TABLE, "auto", 12) == "fast"
    assert backends.choose(TABLE, "auto", 4) == "slow"  # serves, but not preferred at this size
    assert backends.choose(TABLE, "auto", 3) == "slow"
    assert backends.choose(TABLE, "fast", 4) == "fast"  # asked for by name: served
    with pytest.raises(ValueError, match=r"backend: 'fast' serves even sizes, but the size is 3; backend='slow'"):
        backends.choose(TABLE, "fast", 3)
    with pytest.raises(ValueError, match=r"kind: expected one of 'auto', 'fast', 'slow', got 'quick'"):
        backends.choose(TABLE, "quick", 3, key="kind")
    with pytest.raises(TypeError):

        class Incomplete(backends.Engine):  # an engine must say why it cannot serve
            name, serves = "x", "y"

        Incomplete()


def _swing(T=12):
    def swing(x, u):
        th, w = x[..., 0], x[..., 1]
        w = w + (15.0 * torch.sin(th) + 3.0 * u[..., 0]) * 0.05
        return torch.stack(torch.broadcast_tensors(th + 0.05 * w, w), -1)

    problem = br.Problem.from_functions(
        swing,
        lambda x, u: x.square().sum(-1) + 0.01 * u.square().sum(-1),
        lambda x: x.square().sum(-1),
        state_dim=2,
        input_dim=1,
        horizon=T,
    )
    prior = MultivariateNormal(torch.zeros(T, 1, dtype=F64), torch.eye(1, dtype=F64).expand(T, 1, 1))
    return problem, prior


@pytest.fixture
def no_cxx():
    """Inductor without a working C++ compiler (and no cached graphs): every CPU compile fails."""
    import torch._inductor.config as inductor

    torch._dynamo.reset()
    with inductor.patch({"fx_graph_cache": False, "cpp.cxx": ("/nonexistent/c++",)}):
        yield
    torch._dynamo.reset()


@pytest.mark.integration
@needs_compiler
def test_auto_importance_sampling_falls_back_to_eager_with_one_warning(no_cxx):
    problem, prior = _swing(6)
    beta = torch.tensor([1.0, 10.0], dtype=F64)[:, None]
    auto = br.ImportanceSampling(problem, prior, beta, num_samples=32, warm_start=True)  # auto: looped
    eager = br.ImportanceSampling(problem, prior, beta, num_samples=32, warm_start=True, backend="eager")
    assert auto.backend == "looped"
    x = torch.tensor([[0.5, 0.0], [1.0, -0.2]], dtype=F64)[:, None, None, :]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = auto(x, 0, torch.Generator().manual_seed(0))
        second = auto(x, 1, torch.Generator().manual_seed(1))
    mine = [w for w in caught if "backend='auto' chose 'looped', which failed to build" in str(w.message)]
    assert len(mine) == 1 and auto.backend == "eager"
    assert torch.equal(first, eager(x, 0, torch.Generator().manual_seed(0)))
    assert torch.equal(second, eager(x, 1, torch.Generator().manual_seed(1)))
    explicit = br.ImportanceSampling(problem, prior, beta, num_samples=32, backend="compiled")
    with pytest.raises(backends.CompileError, match="backend='compiled': .* failed under torch.compile"):
        explicit(x, 0, torch.Generator().manual_seed(0))


@pytest.mark.integration
@needs_compiler
def test_auto_sv_mpc_falls_back_when_the_kernel_does_not_build(tmp_path, monkeypatch):
    import torchbr.extensions as ext
    from torchbr.experiments.paper_setups import paper_quadrotor

    (tmp_path / "svgd_quadrotor.cpp").write_text("not C++\n")
    monkeypatch.setattr(ext, "CSRC", tmp_path)
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "cache"))
    ext._module.cache_clear()
    try:
        setup = paper_quadrotor()
        kw = dict(num_particles=4, iterations=3, lr=0.1, clip=1.0)
        auto = br.SVMPC(setup.problem, setup.prior, 1e4, backend="auto", **kw)
        assert auto.backend == "native"
        x = setup.x0.mean.expand(2, 6)
        with pytest.warns(RuntimeWarning, match="chose 'native', which failed to build .*running 'eager'"):
            got = auto(x, 0, torch.Generator().manual_seed(0))
        assert auto.backend == "eager"  # the compiled engine serves too, but pays only from 200 iterations
        want = br.SVMPC(setup.problem, setup.prior, 1e4, **kw)(x, 0, torch.Generator().manual_seed(0))
        assert torch.equal(got, want)
    finally:
        ext._module.cache_clear()


def test_auto_importance_sampling_loops_for_a_receding_horizon_and_is_eager_otherwise():
    """The default backend: the looped graph under a warm start (one build serves every command),
    eager for a single call or a shrinking horizon and for the adaptive temperature."""
    problem, prior = _swing(6)
    pick = lambda **kw: br.ImportanceSampling(problem, prior, 1.0, num_samples=8, **kw).backend  # noqa: E731
    assert pick(warm_start=True) == "looped" and pick(warm_start=True, mode="mean") == "looped"
    assert pick() == "eager" and pick(warm_start=True, ess_target=0.5) == "eager"
    assert pick(backend="compiled") == "compiled" and pick(backend="looped") == "looped"


@pytest.mark.parametrize("chunk", [1, 2, 3, 30])
def test_the_looped_cost_equals_the_sequence_cost_from_every_start(chunk):
    """Problem.looped_cost (a while_loop over chunks of steps, eager here) at each start s equals
    sequence_cost of the inputs from s, within the bounds, for chunks that do and do not divide T
    (and one long enough to unroll T)."""
    problem, _ = _swing(7)
    problem = br.Problem(problem.dynamics, problem.cost, 7, u_min=-1.0, u_max=1.0)
    x0 = torch.tensor([[0.5, 0.0], [1.0, -0.2]], dtype=F64)[:, None, :]
    U = 2 * torch.randn(2, 5, 7, 1, dtype=F64, generator=torch.Generator().manual_seed(0))
    for s in range(7):
        got = problem.looped_cost(x0, U, torch.tensor(s), chunk)
        torch.testing.assert_close(got, problem.sequence_cost(x0, U[..., s:, :]), rtol=1e-13, atol=0)


@pytest.mark.integration
@needs_compiler
def test_looped_importance_sampling_builds_once_equals_eager_and_differentiates_eagerly(recwarn):
    """backend="looped": one graph for a shrinking horizon longer than dynamo's recompile limit,
    the eager engine's closed loop to rounding; a call whose β requires grad runs eagerly and gets
    the eager gradient."""
    from torch._dynamo.utils import counters

    problem, prior = _swing(20)  # the steps looped over (more than 2 × LOOP_CHUNK), 20 starts
    beta = torch.tensor([1.0, 10.0, math.inf], dtype=F64)[:, None]
    x0 = torch.tensor([[0.5, 0.0], [1.0, -0.2], [0.1, 0.3]], dtype=F64)
    error = br.GaussianError(torch.tensor([0.0, 0.1], dtype=F64), torch.ones(2, dtype=F64))
    runs = {}
    for backend in ("eager", "looped"):
        policy = br.ImportanceSampling(problem, prior, beta, num_samples=64, backend=backend)
        torch._dynamo.reset()
        counters.clear()
        runs[backend] = br.simulate(problem, policy, x0, error, torch.Generator().manual_seed(3))
    assert counters["stats"]["unique_graphs"] == 1
    torch.testing.assert_close(runs["looped"].states, runs["eager"].states, rtol=1e-10, atol=1e-12)
    assert not [w for w in recwarn if "recompil" in str(w.message).lower()]
    grads = []
    for backend in ("eager", "looped"):
        b = torch.tensor(2.0, dtype=F64, requires_grad=True)
        policy = br.ImportanceSampling(problem, prior, b, num_samples=64, mode="mean", backend=backend)
        (g,) = torch.autograd.grad(policy(x0, 0, torch.Generator().manual_seed(0)).sum(), b)
        grads.append(g)
    assert grads[0] != 0 and torch.equal(grads[1], grads[0])


@pytest.mark.integration
@needs_compiler
def test_a_closed_loop_of_compiled_importance_sampling_compiles_one_graph(recwarn):
    from torch._dynamo.utils import counters

    problem, prior = _swing(12)  # a shrinking horizon longer than dynamo's recompile limit (8)
    beta = torch.tensor([1.0, 10.0, math.inf], dtype=F64)[:, None]
    error = br.GaussianError(torch.tensor([0.0, 0.1], dtype=F64), torch.ones(2, dtype=F64))
    x0 = torch.tensor([[0.5, 0.0], [1.0, -0.2], [0.1, 0.3]], dtype=F64)
    runs = {}
    for mode in ("sample", "mean"):
        for backend in ("eager", "compiled"):
            policy = br.ImportanceSampling(
                problem, prior, beta, num_samples=64, mode=mode, warm_start=mode == "mean", backend=backend
            )
            if backend == "compiled":
                torch._dynamo.reset()
                counters.clear()
            runs[mode, backend] = br.simulate(problem, policy, x0, error, torch.Generator().manual_seed(3))
            if backend == "compiled":
                assert counters["stats"]["unique_graphs"] == 1  # every step t: one graph
        torch.testing.assert_close(runs[mode, "compiled"].states, runs[mode, "eager"].states, rtol=1e-10, atol=1e-12)
    assert not [w for w in recwarn if "recompil" in str(w.message).lower()]


@needs_compiler
def test_auto_cost_table_falls_back_to_torch_when_the_kernel_does_not_build(tmp_path, monkeypatch, paper):
    import torchbr.extensions as ext

    (tmp_path / "lq_table.cpp").write_text("not C++\n")
    monkeypatch.setattr(ext, "CSRC", tmp_path)
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "cache"))
    ext._module.cache_clear()
    beta = torch.tensor([10.0, 100.0, math.inf], dtype=F64)
    try:
        with pytest.warns(RuntimeWarning, match="cost_table: backend='auto' chose 'native', which failed to build"):
            got = br.cost_table(paper.problem, paper.prior, beta, paper.x0)
        with pytest.raises(ext.KernelBuildError, match="backend='native': building the C.. kernel lq_table.cpp"):
            br.cost_table(paper.problem, paper.prior, beta, paper.x0, backend="native")
    finally:
        ext._module.cache_clear()
    assert torch.equal(got, br.cost_table(paper.problem, paper.prior, beta, paper.x0, backend="torch"))


@pytest.mark.integration
@needs_compiler
def test_each_compiled_engine_keeps_its_own_graphs_past_dynamos_recompile_limit(recwarn):
    """backends.compile_method gives every instance its own dynamo cache: ten engines of one class
    in a process each run their own graph (a shared cache stops at 8 and runs the rest eagerly)."""
    from torch._dynamo.utils import counters

    class Scale:
        def __init__(self):
            self.run = backends.compile_method(self._impl)

        def _impl(self, x):
            return x * 3.0 + 1.0

    torch._dynamo.reset()
    counters.clear()
    x = torch.arange(4, dtype=F64)
    for _ in range(10):
        assert torch.equal(Scale().run(x), x * 3.0 + 1.0)
    assert counters["stats"]["unique_graphs"] == 10
    assert not [w for w in recwarn if "recompile_limit" in str(w.message)]


@pytest.mark.integration
@needs_compiler
def test_looped_graphs_of_different_systems_never_share_a_cached_build():
    """The looped engine's graphs are cached on disk (its while_loop marked cacheable): two systems
    whose graphs differ only inside the loop's body, built one after the other with dynamo's
    in-process state reset in between, each give their own eager closed loop."""

    def system(gain):
        def swing(x, u):
            th, w = x[..., 0], x[..., 1]
            w = w + (gain * torch.sin(th) + 3.0 * u[..., 0]) * 0.05
            return torch.stack(torch.broadcast_tensors(th + 0.05 * w, w), -1)

        cost = lambda x, u: x.square().sum(-1) + 0.01 * u.square().sum(-1)  # noqa: E731
        return br.Problem.from_functions(swing, cost, state_dim=2, input_dim=1, horizon=20)

    prior = MultivariateNormal(torch.zeros(20, 1, dtype=F64), torch.eye(1, dtype=F64).expand(20, 1, 1))
    x0 = torch.tensor([[0.5, 0.0], [1.0, -0.2]], dtype=F64)
    for gain in (15.0, 5.0):
        problem, runs = system(gain), []
        torch._dynamo.reset()
        for backend in ("looped", "eager"):
            policy = br.ImportanceSampling(problem, prior, 2.0, num_samples=32, warm_start=True, backend=backend)
            runs.append(br.simulate(problem, policy, x0, None, torch.Generator().manual_seed(0), steps=3).states)
        torch.testing.assert_close(runs[0], runs[1], rtol=1e-10, atol=1e-12)
