"""The GW engine against POT, and its invariants (CPU, small problems)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import ot
import pytest

from gwil_jax import gw

T = 40


def _walk(rng, steps, dim):
    return np.cumsum(rng.normal(size=(steps, dim)), axis=0)


def _dist(x, mask=None):
    return gw.pairwise_distances(jnp.asarray(x, jnp.float32), None if mask is None else jnp.asarray(mask))


@functools.lru_cache(maxsize=None)
def _batched(method):
    return jax.jit(jax.vmap(functools.partial(gw.solve, method=method)))


@pytest.fixture(scope="module")
def pairs():
    """Eight random-walk pairs of different dimensions (3-d expert, 5-d agent) with POT's answers."""
    rng = np.random.default_rng(0)
    Ce, Ca, pot_cg, pot_ent = [], [], [], []
    for _ in range(8):
        ce = np.asarray(_dist(_walk(rng, T, 3)), np.float64)
        ca = np.asarray(_dist(_walk(rng, T, 5)), np.float64)
        p = q = ot.unif(T)
        _, log = ot.gromov.gromov_wasserstein(ce, ca, p, q, "square_loss", log=True)
        # 30 outer iterations: the same GW² to 2e-6 (relative) as 1000, in 60 % of the time.
        plan = ot.gromov.entropic_gromov_wasserstein(ce, ca, p, q, "square_loss", epsilon=5e-3, max_iter=30)
        pot_ent.append(ot.gromov.gwloss(*ot.gromov.init_matrix(ce, ca, p, q, "square_loss"), plan))
        Ce.append(ce), Ca.append(ca), pot_cg.append(log["gw_dist"])
    stack = lambda xs: jnp.asarray(np.stack(xs), jnp.float32)  # noqa: E731
    return stack(Ce), stack(Ca), np.array(pot_cg), np.array(pot_ent)


def test_pairwise_distances_matches_numpy():
    x = np.random.default_rng(1).normal(size=(30, 4)) * 100.0 + 1e3
    ref = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.testing.assert_allclose(_dist(x), ref / ref.max(), atol=1e-5)


def test_cg_matches_or_beats_pot(pairs):
    Ce, Ca, pot_cg, _ = pairs
    out = _batched("cg")(Ce, Ca)
    ratio = np.asarray(out.cost) / pot_cg
    plan = np.asarray(out.coupling)
    np.testing.assert_allclose(plan.sum(2), 1.0 / T, atol=1e-4)
    np.testing.assert_allclose(plan.sum(1), 1.0 / T, atol=1e-4)
    assert np.median(ratio) <= 1.02, ratio
    assert np.mean(ratio <= 1.02) >= 0.75, ratio
    # The reported cost is the GW² of the returned plan, recomputed independently here.
    for k in range(2):
        ce, ca = np.asarray(Ce[k], np.float64), np.asarray(Ca[k], np.float64)
        ref = ot.gromov.gwloss(*ot.gromov.init_matrix(ce, ca, plan[k].sum(1), plan[k].sum(0), "square_loss"), plan[k])
        np.testing.assert_allclose(out.cost[k], ref, rtol=1e-4)


def test_coarsened_cg_matches_pot_on_smooth_trajectories():
    """Solved on every 4th step and spread back along the blocks' diagonals (`coarsen=4`), then
    polished."""
    rng = np.random.default_rng(0)
    n = 96

    def smooth(dim):  # a walk with inertia: neighbouring steps are close
        velocity = np.cumsum(rng.normal(size=(n, dim)), axis=0) * 0.1
        return np.cumsum(velocity + 0.3 * rng.normal(size=(n, dim)), axis=0)

    Ce = jnp.stack([_dist(smooth(3)) for _ in range(4)])
    Ca = jnp.stack([_dist(smooth(5)) for _ in range(4)])
    pot = [ot.gromov.gromov_wasserstein(np.asarray(ce, np.float64), np.asarray(ca, np.float64), ot.unif(n), ot.unif(n),
                                        "square_loss", log=True)[1]["gw_dist"] for ce, ca in zip(Ce, Ca)]
    solve = functools.partial(gw.solve, coarsen=4, epsilon=1e-5, max_iters=60)
    out, raw = jax.vmap(solve)(Ce, Ca), jax.vmap(functools.partial(solve, polish=False))(Ce, Ca)
    ratio = np.asarray(out.cost) / np.array(pot)
    assert np.median(ratio) <= 1.002 and ratio.max() <= 1.02, ratio
    # The polishing step (towards the sorted plan's vertex, line-searched) never raises GW².
    assert np.all(np.asarray(out.cost) <= np.asarray(raw.cost) * (1 + 1e-6)), (out.cost, raw.cost)
    # It closes most of the coarse solve's excess over POT's local minimum (a median 0.00177 ->
    # 0.00055 on an AMD EPYC; how much one pair gains moves with the CPU's float rounding).
    excess = lambda cost: np.median(np.asarray(cost) / np.array(pot) - 1)  # noqa: E731
    assert excess(out.cost) < 0.5 * excess(raw.cost), (out.cost, raw.cost, pot)
    plan = np.asarray(out.coupling)
    np.testing.assert_allclose(plan.sum(2), 1.0 / n, atol=1e-6)
    np.testing.assert_allclose(plan.sum(1), 1.0 / n, atol=1e-6)
    np.testing.assert_allclose(out.cost, jax.vmap(gw.gw_cost)(Ce, Ca, out.coupling), rtol=1e-6)


def test_entropic_matches_pot(pairs):
    Ce, Ca, _, pot_ent = pairs
    out = _batched("entropic")(Ce, Ca)
    np.testing.assert_allclose(np.asarray(out.cost), pot_ent, rtol=2e-2)
    assert float(jnp.max(out.marginal_error)) < 1e-4


def test_rigid_transform_gives_zero_gw_and_the_permutation():
    """Theorem 1: an isometry (rotation, reflection, translation, embedding in 5-d)."""
    rng = np.random.default_rng(2)
    x = _walk(rng, T, 3)
    Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    Q[:, 0] *= -1.0  # make sure a reflection is involved
    y = np.concatenate([x, np.zeros((T, 2))], axis=1) @ Q.T + 7.0
    perm = rng.permutation(T)
    out = gw.solve(_dist(x), _dist(y[perm]))
    assert float(out.cost) < 1e-5
    np.testing.assert_array_equal(np.argmax(np.asarray(out.coupling), axis=1), np.argsort(perm))


@pytest.mark.parametrize("method,coarsen", [("cg", 1), ("entropic", 1), ("cg", 4)])
def test_padding_is_invisible(method, coarsen):
    # Not seed 3: its problem has two local minima 2.2 % apart (GW² 0.0390, 0.0399), and under
    # jax 0.12 with the suite's XLA flags the padded solve's float order takes the other one.
    rng = np.random.default_rng(4)
    n, m, pad = 30, 25, 10
    xe, xa = _walk(rng, n, 4), _walk(rng, m, 6)
    solve = jax.jit(functools.partial(gw.solve, method=method, coarsen=coarsen))  # op by op: ~10 s more
    ref = solve(_dist(xe), _dist(xa))

    mask = np.arange(m + pad) < m
    xa_pad = np.concatenate([xa, rng.normal(size=(pad, 6)) * 1e3])  # garbage in the padding
    Ca_pad = _dist(xa_pad, mask)
    b = jnp.asarray(mask / m, jnp.float32)
    out = solve(_dist(xe), Ca_pad, b=b)  # m = 25: a part-padded block

    # Nothing of the padding leaks: no mass on it, and the cost and rewards are those of the
    # coupling's valid block on the unpadded problem.
    np.testing.assert_array_equal(np.asarray(out.coupling[:, m:]), 0.0)
    r = gw.pseudo_rewards(_dist(xe), Ca_pad, out.coupling, b=b)
    np.testing.assert_array_equal(np.asarray(r[m:]), 0.0)
    r_unpadded = gw.pseudo_rewards(_dist(xe), _dist(xa), out.coupling[:, :m])
    np.testing.assert_allclose(r[:m], r_unpadded, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(-r_unpadded.sum(), out.cost, rtol=1e-4)
    # Same problem, other array shapes: float32 summation order differs, and exp(·/ε) at
    # ε = 1e-4 amplifies it to ~1e-5 on entries of size 1/30. The coarsened solve refines a
    # coarse plan by local search, and that difference can tip it into another local minimum
    # (1-3 % apart on seeds 3-5 of this problem, under jax's default and its
    # disable_most_optimizations flags): there only the cost is compared.
    if coarsen == 1:
        np.testing.assert_allclose(out.coupling[:, :m], ref.coupling, atol=5e-5)
        np.testing.assert_allclose(out.cost, ref.cost, rtol=1e-3, atol=1e-8)
    else:
        np.testing.assert_allclose(out.cost, ref.cost, rtol=0.05)


def test_pseudo_rewards_sum_to_minus_gw(pairs):
    Ce, Ca, _, _ = pairs
    out = gw.solve(Ce[0], Ca[0])
    r = gw.pseudo_rewards(Ce[0], Ca[0], out.coupling)
    assert r.shape == (T,)
    assert np.all(np.asarray(r) <= 1e-9)
    np.testing.assert_allclose(r.sum(), -out.cost, rtol=1e-4)
    # Brute force over the 4-index sum on a tiny problem.
    ce, ca, plan = np.asarray(Ce[0][:6, :6]), np.asarray(Ca[0][:5, :5]), np.random.default_rng(4).random((6, 5))
    plan /= plan.sum()
    loss = (ce[:, :, None, None] - ca[None, None, :, :]) ** 2  # indices (i, i', j, j')
    brute = -np.einsum("ikjl,ij,kl->j", loss, plan, plan)
    np.testing.assert_allclose(gw.pseudo_rewards(jnp.asarray(ce), jnp.asarray(ca), jnp.asarray(plan)), brute, rtol=1e-4)


@pytest.fixture(scope="module")
def reversed_spiral():
    """An expert spiral (2-d, T steps) and the agent's copy of it traversed backwards (3-d, noisy):
    an isometry up to the noise, so GW² is ~0 along the anti-diagonal."""
    t = np.linspace(0.0, 2.0 * np.pi, T)
    x = np.exp(t / 3.0)[:, None] * np.stack([np.cos(t), np.sin(t)], 1)
    y = np.concatenate([x[::-1], np.zeros((T, 1))], 1) + 0.05 * np.random.default_rng(7).normal(size=(T, 3))
    return _dist(x), _dist(y)


@pytest.mark.parametrize("method,coarsen", [("cg", 1), ("cg", 2), ("entropic", 1)])
def test_fused_gw_matches_pot_and_prices_the_time_reversal(reversed_spiral, method, coarsen):
    """GW² + w <L, T> with L the time-alignment cost: POT's fused GW at alpha = 1 / (1 + w) (its
    objective is alpha × ours; its entropic epsilon likewise alpha × ours)."""
    Ce, Ca = reversed_spiral
    a = b = jnp.full(T, 1.0 / T)
    L = gw.time_alignment_cost(a, b)
    solve = functools.partial(gw.solve, method=method, coarsen=coarsen, **({"epsilon": 1e-5} if coarsen > 1 else {}))
    plain = solve(Ce, Ca)
    assert float(plain.linear_term) == 0.0 and float(plain.cost) < 5e-3  # entropic: blurred
    if method == "cg":  # matched backwards: the last agent step to the first expert step
        assert float(gw.linear_part(L, plain.coupling)) > 0.3
    f64 = lambda z: np.asarray(z, np.float64)  # noqa: E731
    for w in (0.1, 1.0):
        out = solve(Ce, Ca, linear_cost=w * L)
        alpha = 1.0 / (1.0 + w)
        if method == "cg":
            P = ot.gromov.fused_gromov_wasserstein(f64(L), f64(Ce), f64(Ca), f64(a), f64(b), "square_loss", alpha=alpha)
        else:
            P = ot.gromov.entropic_fused_gromov_wasserstein(f64(L), f64(Ce), f64(Ca), f64(a), f64(b), "square_loss",
                                                            epsilon=5e-3 * alpha, alpha=alpha, max_iter=100)
        pot = float(gw.gw_cost(Ce, Ca, jnp.asarray(P, jnp.float32)) + w * jnp.sum(L * P))
        assert float(out.cost) <= pot * (1.0 + (1e-3 if method == "entropic" else 1e-4)), (w, float(out.cost), pot)
        if method == "entropic":
            np.testing.assert_allclose(out.cost, pot, rtol=1e-3)
        np.testing.assert_allclose(out.linear_term, w * jnp.sum(L * out.coupling), rtol=1e-4)
        np.testing.assert_allclose(out.cost - out.linear_term, gw.gw_cost(Ce, Ca, out.coupling), rtol=1e-4, atol=1e-7)
        r = gw.pseudo_rewards(Ce, Ca, out.coupling, linear_cost=w * L)
        np.testing.assert_allclose(-r.sum(), out.cost, rtol=1e-4)
    assert float(out.linear_term) < 0.01  # at w = 1 the coupling runs forward in time


def test_time_alignment_cost_stretches_each_trajectory_over_its_own_steps():
    a = jnp.full(5, 0.2)
    b = jnp.asarray([1 / 3, 1 / 3, 1 / 3, 0.0, 0.0])  # three steps, then padding
    L = np.asarray(gw.time_alignment_cost(a, b))
    np.testing.assert_allclose(L[:, :3], (np.linspace(0, 1, 5)[:, None] - np.linspace(0, 1, 3)[None]) ** 2, atol=1e-7)
    np.testing.assert_array_equal(L[:, 3:], 0.0)


def test_vmap_and_jit_equal_single_calls(pairs):
    Ce, Ca, _, _ = pairs
    batched = _batched("cg")(Ce, Ca)
    jitted = jax.jit(gw.solve)
    for k in range(len(Ce)):
        single, compiled = gw.solve(Ce[k], Ca[k]), jitted(Ce[k], Ca[k])
        # A compiled program, and more so a batched matmul, sums in another order than op-by-op
        # execution; at ε = 1e-4 that float noise can move a little mass between near-tied
        # matches (jaxlib 0.10.1: 0.011 of it in one of these pairs), never the cost.
        np.testing.assert_allclose(compiled.cost, single.cost, rtol=1e-4)
        np.testing.assert_allclose(batched.cost[k], single.cost, rtol=5e-3)
        for other in (compiled.coupling, batched.coupling[k]):
            assert float(jnp.abs(other - single.coupling).sum()) < 0.05


def test_batched_pseudo_rewards_match_float64_at_200_steps():
    """Jitted and vmapped over two episodes of 200 compared steps (the main job's shape), the
    pseudo-rewards equal their definition evaluated in float64. jaxlib 0.10.2's CPU compiler
    sums this product wrongly (jax-ml/jax#39103): 2.5 % off here, and on cheetah → walker
    episodes positive rewards; pyproject.toml excludes it. At 40 steps it is exact."""
    rng = np.random.default_rng(7)
    n, m = 2, 200
    Ce = _dist(_walk(rng, m, 5))
    Ca = jnp.stack([_dist(_walk(rng, m, 5)) for _ in range(n)])
    plans = jnp.asarray(rng.dirichlet(np.ones(m), size=(n, m)) / m, jnp.float32)  # rows sum to 1/m
    rewards = np.asarray(jax.jit(jax.vmap(lambda C, plan: gw.pseudo_rewards(Ce, C, plan)))(Ca, plans))
    ce = np.asarray(Ce, np.float64)
    for k in range(n):
        ca, plan = np.asarray(Ca[k], np.float64), np.asarray(plans[k], np.float64)
        const = (ce**2 @ plan.sum(1))[:, None] + (ca**2 @ plan.sum(0))[None, :]
        expected = -((const - 2 * ce @ plan @ ca) * plan).sum(0)  # Σ_i (C_e - C_a)² ⊗ plan, column j
        np.testing.assert_allclose(rewards[k], expected, rtol=1e-4)


@pytest.mark.parametrize(
    "name,xe,xa",
    [
        ("constant", np.zeros((12, 3)), np.ones((10, 2))),
        ("repeated", np.repeat(np.arange(4.0)[:, None], 3, 0), np.repeat(np.arange(3.0)[:, None], 4, 0)),
        ("single step", np.ones((1, 3)), np.ones((1, 2))),
        ("huge scale", np.random.default_rng(5).normal(size=(12, 3)) * 1e18, np.random.default_rng(6).normal(size=(9, 2))),
        ("tiny scale", np.random.default_rng(7).normal(size=(12, 3)) * 1e-18, np.random.default_rng(8).normal(size=(9, 2))),
    ],
)
def test_degenerate_inputs_stay_finite(name, xe, xa):
    Ce, Ca = _dist(xe), _dist(xa)
    assert np.all(np.isfinite(np.asarray(Ce))) and float(Ce.max()) <= 1.0
    for method in ("cg", "entropic"):
        out = gw.solve(Ce, Ca, method=method)
        plan = np.asarray(out.coupling)
        assert np.all(np.isfinite(plan)) and np.all(plan >= 0), name
        np.testing.assert_allclose(plan.sum(1), 1.0 / len(xe), atol=1e-5)
        np.testing.assert_allclose(plan.sum(0), 1.0 / len(xa), atol=1e-5)
        assert np.isfinite(float(out.cost)) and float(out.cost) >= -1e-6
        assert np.all(np.isfinite(np.asarray(gw.pseudo_rewards(Ce, Ca, out.coupling))))


def test_starting_plans_keep_the_marginals_and_start_with_the_independent_plan():
    a = jnp.asarray(np.r_[np.arange(1.0, 8.0), 0.0, 0.0] / 28.0, jnp.float32)  # a ramp, two padded steps
    b = jnp.asarray(np.random.default_rng(2).dirichlet(np.ones(6)), jnp.float32)
    plans = np.asarray(gw.starting_plans(a, b, 4))
    assert plans.shape == (4, 9, 6) and plans.min() >= 0.0
    np.testing.assert_allclose(plans.sum(2), np.broadcast_to(a, (4, 9)), atol=1e-6)
    np.testing.assert_allclose(plans.sum(1), np.broadcast_to(b, (4, 6)), atol=1e-6)
    np.testing.assert_allclose(plans[0], np.outer(a, b), atol=1e-7)
    assert len({p.tobytes() for p in plans}) == 4  # distinct phases


def test_more_starts_find_the_phase_of_a_periodic_trajectory():
    """A loop traced three times against a rotated, phase-shifted copy with one more dimension:
    GW² has a local minimum per phase alignment. POT's CG from the independent plan stops in a
    poor one; `starts=5` finds what POT finds from the best of the same five plans."""
    s = 2 * np.pi * (3 * np.arange(T) / T)[:, None] + np.array([0.0, 2 * np.pi * 0.25])
    curve = lambda s: np.stack([np.cos(s), np.sin(s), 0.5 * np.cos(2 * s), 0.3 * np.sin(3 * s)], -1)  # noqa: E731
    rotation = np.linalg.qr(np.random.default_rng(0).normal(size=(4, 4)))[0]
    Ce, Ca = _dist(curve(s[:, 0])[:, :3]), _dist(curve(s[:, 1]) @ rotation)
    u = ot.unif(T)
    pot = [ot.gromov.gromov_wasserstein2(np.asarray(Ce, np.float64), np.asarray(Ca, np.float64), u, u,
                                         "square_loss", G0=np.asarray(p, np.float64))
           for p in gw.starting_plans(jnp.asarray(u, jnp.float32), jnp.asarray(u, jnp.float32), 5)]
    out = gw.solve(Ce, Ca, starts=5)
    assert float(out.cost) <= 1.01 * min(pot) + 1e-6, (float(out.cost), pot)
    assert float(out.cost) < 0.3 * pot[0], (float(out.cost), pot)
    np.testing.assert_allclose(np.asarray(out.coupling).sum(1), u, atol=1e-4)


def test_bad_arguments_raise_clear_errors():
    C = jnp.zeros((4, 4))
    with pytest.raises(ValueError, match="unknown GW method"):
        gw.solve(C, C, method="sinkhorn")
    with pytest.raises(ValueError, match="at least 1"):
        gw.solve(C, C, max_iters=0)
    with pytest.raises(ValueError, match="coarsen must be a positive integer"):
        gw.solve(C, C, coarsen=0)
    with pytest.raises(ValueError, match="starts must be a positive integer"):
        gw.solve(C, C, starts=0)
    with pytest.raises(AssertionError):
        gw.solve(C, jnp.zeros((4, 3)))
