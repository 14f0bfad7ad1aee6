"""Batched Gromov-Wasserstein between trajectories, and the GWIL pseudo-rewards.

Everything here is a pure function of arrays: `jax.jit` and `jax.vmap` over a batch of
episodes work directly. Iteration counts are fixed (`lax.scan`); converged problems are frozen
under a mask rather than exiting a `while_loop`, so a vmapped batch costs the same as one.

Notation (square loss, symmetric cost matrices):
  C_e (n × n)  expert distance matrix,   p (n,) expert marginal,
  C_a (m × m)  agent distance matrix,    q (m,) agent marginal,
  T   (n × m)  coupling with T 1 = p, Tᵀ 1 = q.
  GW²(T) = Σ_{i,i',j,j'} (C_e[i,i'] - C_a[j,j'])² T[i,j] T[i',j']
         = <const, T> - 2 <C_e T C_a, T>,   const = (C_e²) p 1ᵀ + 1 ((C_a²) q)ᵀ
(Peyré, Cuturi & Solomon 2016, Prop. 1), so a gradient costs two matrix products.
With a linear cost L (n × m), `solve` minimises the fused objective GW²(T) + <L, T>
(fused GW, Vayer et al. 2019); `time_alignment_cost` is the L that charges matching steps at
different elapsed fractions of their trajectories.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp
from jax import lax

_METHODS = ("cg", "entropic")


class GWOutput(NamedTuple):
    """Result of `solve`.

    Attributes:
      coupling: (n, m) transport plan; rows sum to `a`, columns to `b`.
      cost: () objective of `coupling`: GW² under the square loss, plus `linear_term` (so GW²
        is cost - linear_term).
      n_iters: () int32, outer iterations run before the stopping rule froze the problem.
      rel_change: () relative change of the cost at the last outer iteration run.
      gap: () Frank-Wolfe gap <G/2, T - P> at the last iteration run, G the linear step's cost
        (POT's ∇GW², plus the linear cost; for `cg` an upper bound on the suboptimality of a
        convex problem, a stationarity measure here).
      marginal_error: () max |T 1 - a| + max |Tᵀ 1 - b| of the returned coupling.
      converged: () bool, the stopping rule fired before the iteration budget ran out.
      linear_term: () <linear_cost, coupling> of a fused `solve`; 0 without a linear cost.
    """

    coupling: jax.Array
    cost: jax.Array
    n_iters: jax.Array
    rel_change: jax.Array
    gap: jax.Array
    marginal_error: jax.Array
    converged: jax.Array
    linear_term: jax.Array


def pairwise_distances(x: jax.Array, mask: Optional[jax.Array] = None,
                       scale: Optional[float | jax.Array] = None) -> jax.Array:
    """Euclidean distances between the rows of `x`, divided by their max over valid pairs.

    Args:
      x: (T, d) features (e.g. state-action vectors of one episode).
      mask: optional (T,) bool, True on valid steps of a padded episode.
      scale: divide by this (> 0) instead of the max, e.g. another trajectory's max distance,
        so that the size of this one counts (dividing by its own max makes GW blind to scale).
    Returns:
      (T, T) symmetric, zero diagonal, max 1 over valid pairs (all zeros if every valid point
      coincides; with `scale`, max = own max / scale); zero on rows and columns of padded steps.
    """
    chex.assert_rank(x, 2)
    x = x.astype(jnp.float32)
    if mask is None:
        mask = jnp.ones(x.shape[0], bool)
    chex.assert_shape(mask, (x.shape[0],))
    w = mask.astype(x.dtype)
    # Centre on the valid mean: the Gram form |x|² + |y|² - 2xy loses digits far from 0.
    centre = (w @ x) / jnp.maximum(w.sum(), 1.0)
    x = jnp.where(mask[:, None], x - centre, 0.0)
    sq = jnp.sum(x * x, axis=1)
    gram = jnp.matmul(x, x.T, precision=lax.Precision.HIGHEST)
    d2 = jnp.maximum(sq[:, None] + sq[None, :] - 2.0 * gram, 0.0)
    valid = mask[:, None] & mask[None, :] & ~jnp.eye(x.shape[0], dtype=bool)
    d = jnp.where(valid, jnp.sqrt(jnp.where(valid, d2, 1.0)), 0.0)
    if scale is not None:
        return d / scale
    dmax = jnp.max(d)
    return d / jnp.where(dmax > 0, dmax, 1.0)


def _uniform(mask: jax.Array) -> jax.Array:
    w = mask.astype(jnp.float32)
    return w / jnp.maximum(w.sum(), 1.0)


def _marginals(C_e, C_a, a, b):
    n, m = C_e.shape[0], C_a.shape[0]
    chex.assert_shape(C_e, (n, n))
    chex.assert_shape(C_a, (m, m))
    a = _uniform(jnp.ones(n, bool)) if a is None else jnp.asarray(a, jnp.float32)
    b = _uniform(jnp.ones(m, bool)) if b is None else jnp.asarray(b, jnp.float32)
    chex.assert_shape(a, (n,))
    chex.assert_shape(b, (m,))
    return C_e.astype(jnp.float32), C_a.astype(jnp.float32), a, b


def _const_term(C_e, C_a, a, b):
    """(n, m) term of the square-loss tensor product that depends on the marginals only."""
    return ((C_e * C_e) @ a)[:, None] + ((C_a * C_a) @ b)[None, :]


def _sandwich(C_e, T, C_a, precision):
    return jnp.matmul(jnp.matmul(C_e, T, precision=precision), C_a, precision=precision)


def gw_cost(C_e: jax.Array, C_a: jax.Array, coupling: jax.Array) -> jax.Array:
    """GW² of `coupling` (n × m) under the square loss, in full float32 precision."""
    return _cost_given(C_e, C_a, coupling, _sandwich(C_e, coupling, C_a, lax.Precision.HIGHEST))


def linear_part(linear_cost: Optional[jax.Array], coupling: jax.Array) -> jax.Array:
    """() <linear_cost, coupling>, 0 if linear_cost is None."""
    return jnp.zeros((), jnp.float32) if linear_cost is None else jnp.sum(linear_cost * coupling)


def time_alignment_cost(a: jax.Array, b: jax.Array) -> jax.Array:
    """(n, m) squared difference of elapsed fractions, (s_i - u_j)², between the steps of two
    trajectories with masses a (n,) and b (m,): s_i is the expert's step i's position in its
    trajectory, i / (number of its steps of positive mass - 1) ∈ [0, 1], u_j the agent's (so an
    episode that ended early is stretched over [0, 1] too). As `solve`'s `linear_cost` it charges a
    coupling for matching steps at different times: a time reversal, which every GW² is blind
    to, pays <L, T> ≈ 1/3 for uniform masses, a plan along the diagonal 0. Zero-mass steps get 0."""
    def fraction(w):
        valid = w > 0
        return jnp.where(valid, jnp.cumsum(valid) - 1.0, 0.0) / jnp.maximum(valid.sum() - 1.0, 1.0)

    s, u = fraction(a), fraction(b)
    valid = (a > 0)[:, None] & (b > 0)[None, :]
    return jnp.where(valid, (s[:, None] - u[None, :]) ** 2, 0.0)


def start_anchor_cost(from_start_e: jax.Array, from_start_a: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """(n, m) squared difference of each step's distance from its own trajectory's first step,
    (d_e[i] - d_a[j])², between trajectories whose steps lie at distances d_e = `from_start_e`
    (n,) and d_a = `from_start_a` (m,) from their first (C_e[:, 0] and C_a[:, 0] of their
    distance matrices) and carry masses a (n,), b (m,); zero-mass steps get 0. Both trajectories
    start in their task's initial state, so as `solve`'s `linear_cost` it charges a coupling for
    matching a step far from the demo's start with one near the agent's: the demo's upright rest
    with a hanging pole (a mirror image every GW² is blind to). An isometric copy from the same
    start still costs 0 on the diagonal, and unlike `time_alignment_cost` the pace is free."""
    valid = (a > 0)[:, None] & (b > 0)[None, :]
    return jnp.where(valid, (from_start_e[:, None] - from_start_a[None, :]) ** 2, 0.0)


def rest_offset_cost(at_rest_e: jax.Array, offset_a: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """(n, m) cost of matching expert step i with agent step j: offset_a[j]² where the demo is at
    rest on step i (`at_rest_e` (n,) bool), else 0. offset_a (m,) is how far each agent step has
    moved along coordinates the demo lacks; a (n,), b (m,) the masses, zero-mass steps get 0. As
    `solve`'s `linear_cost` it charges an agent for standing off its start while matched to the
    demo's rest, and leaves every move it makes while matched to the demo's motion free."""
    valid = (a > 0)[:, None] & (b > 0)[None, :] & at_rest_e[:, None]
    return jnp.where(valid, offset_a[None, :] ** 2, 0.0)


def feature_cost(x_e: jax.Array, x_a: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """(n, m) squared Euclidean distance |x_e[i] - x_a[j]|² between the features x_e (n, d) and
    x_a (m, d) of two trajectories whose dimensions correspond one to one, with masses a (n,) and
    b (m,); zero-mass steps get 0. As `solve`'s `linear_cost` it is fused GW's feature term (Vayer
    et al. 2019): it charges what GW's distances cannot see, where a step lies, not only how far
    it lies from the others."""
    valid = (a > 0)[:, None] & (b > 0)[None, :]
    sq = jnp.sum((x_e[:, None, :] - x_a[None, :, :]) ** 2, axis=-1)
    return jnp.where(valid, sq, 0.0)


def _cost_given(C_e, C_a, T, CTC):
    """GW² of T given its product C_e T C_a, at T's own marginals."""
    return jnp.sum((_const_term(C_e, C_a, T.sum(1), T.sum(0)) - 2.0 * CTC) * T)


def _round_to_marginals(P, a, b):
    """Project a positive plan onto {P 1 = a, Pᵀ 1 = b} (Altschuler et al. 2017, Alg. 2).

    The Frank-Wolfe direction P - T then has zero marginals, so T stays feasible to float
    precision however few Sinkhorn iterations produced P.
    """
    r = P.sum(1)
    P = P * jnp.minimum(a / jnp.where(r > 0, r, 1.0), 1.0)[:, None]
    c = P.sum(0)
    P = P * jnp.minimum(b / jnp.where(c > 0, c, 1.0), 1.0)[None, :]
    # Clamped at 0 so that rounding noise cannot make err_a_i / Σ err_a exceed 1.
    err_a = jnp.maximum(a - P.sum(1), 0.0)
    err_b = jnp.maximum(b - P.sum(0), 0.0)
    return P + jnp.outer(err_a, err_b) / jnp.maximum(jnp.sum(err_a), 1e-30)


def _sinkhorn(G, log_a, log_b, f, g, eps, n_iters):
    """Log-domain Sinkhorn for min <G, P> - eps H(P), warm-started from duals (f, g).

    Returns the duals and the plan P_ij = exp((f_i + g_j - G_ij) / eps). Steps of zero mass
    (padding) have log marginal -inf and keep dual -inf, so they drop out of every
    log-sum-exp and get zero rows/columns; -inf never meets +inf, so no NaN appears.
    """

    def body(_, fg):
        f, g = fg
        f = eps * (log_a - jax.nn.logsumexp((g[None, :] - G) / eps, axis=1))
        g = eps * (log_b - jax.nn.logsumexp((f[:, None] - G) / eps, axis=0))
        return f, g

    f, g = lax.fori_loop(0, n_iters, body, (f, g))
    P = jnp.exp((f[:, None] + g[None, :] - G) / eps)
    return f, g, P


def _sinkhorn_kernel(G, a, b, log_a, f, g, eps, n_iters, block, dtype):
    """The same problem as `_sinkhorn`, in scaling form on a stored kernel.

    Every `block` iterations: one log-domain update of f (so that each row of the kernel sums
    to a_i: no entry can overflow), the dual-absorbed kernel K = exp((f ⊕ g - G)/eps) stored in
    `dtype`, then `block` scaling iterations v = b / Kᵀ u, u = a / K v — two passes that read
    K once each, where a log-domain iteration reads G and exponentiates it twice — and u, v
    absorbed back into f, g. A bfloat16 kernel halves the bytes again; its
    rounding (2⁻⁸ relative) perturbs the plan, which is rounded onto the marginals afterwards.
    """
    tiny = jnp.finfo(jnp.float32).tiny

    def absorb(f, g, iters):
        f = eps * (log_a - jax.nn.logsumexp((g[None, :] - G) / eps, axis=1))
        K = jnp.exp((f[:, None] + g[None, :] - G) / eps).astype(dtype)

        def scale(_, uv):
            u, v = uv
            # Elementwise products and sums rather than matmuls: the same reduction order at any
            # padded width, so zero-mass padding changes no bit of the result.
            v = b / jnp.maximum(jnp.sum(K * u[:, None], axis=0, dtype=jnp.float32), tiny)
            u = a / jnp.maximum(jnp.sum(K * v[None, :], axis=1, dtype=jnp.float32), tiny)
            return u, v

        u, v = lax.fori_loop(0, iters, scale, (jnp.ones_like(f), jnp.ones_like(g)))
        # Zero mass (padding) gives u = 0: its dual stays -inf, as in the log domain.
        return f + eps * jnp.log(u), g + eps * jnp.log(v)

    # `n_iters` iterations in all: full blocks, then one shorter block for the remainder.
    full, rest = divmod(n_iters, block)
    f, g = lax.fori_loop(0, full, lambda _, fg: absorb(*fg, block), (f, g))
    if rest:
        f, g = absorb(f, g, rest)
    P = jnp.exp((f[:, None] + g[None, :] - G) / eps)
    return f, g, P


def _blocks(C, w, k):
    """Coarsen one space by `k`: each block of k consecutive steps (the last one padded with
    zero mass) becomes its first step of positive mass, carrying the block's mass.

    Returns the coarse distances (n_c × n_c), the coarse masses (n_c,), the fine masses
    padded to n_c·k steps, reshaped (n_c, k), and the coarse steps' fine indices (n_c,).
    """
    n_c = -(-C.shape[0] // k)
    pad = n_c * k - C.shape[0]
    w_blocks = jnp.pad(w, (0, pad)).reshape(n_c, k)
    rep = jnp.arange(n_c) * k + jnp.argmax(w_blocks > 0, axis=1)
    C = jnp.pad(C, ((0, pad), (0, pad)))
    return C[rep][:, rep], w_blocks.sum(1), w_blocks, rep


def _monotone(u, v):
    """The monotone (north-west corner) coupling of two 1-D masses, each summing to 1:
    (..., n) × (..., m) → (..., n, m); π_ij = |[U_{i-1}, U_i] ∩ [V_{j-1}, V_j]| with U, V their
    cumulative sums. Computed in integer units of 2⁻³⁰: a float32 cumsum drifts by ~1e-7, which
    would shift the plan's marginals by more than the GW² differences `_polish` decides on."""
    scale = 2.0**30
    u, v = jnp.round(u * scale).astype(jnp.int32), jnp.round(v * scale).astype(jnp.int32)
    U, V = jnp.cumsum(u, -1), jnp.cumsum(v, -1)
    lo = jnp.maximum((U - u)[..., :, None], (V - v)[..., None, :])
    return jnp.maximum(jnp.minimum(U[..., :, None], V[..., None, :]) - lo, 0).astype(jnp.float32) / scale


def _sorted_vertex(T, a, b):
    """A vertex-like plan near T (n × m): the expert's steps ordered by the mean agent step T
    matches each to, then coupled monotonically to the agent's steps in their order — a
    permutation for uniform masses with n = m. Zero-mass steps sort last and get no mass."""
    matched = T @ jnp.arange(T.shape[1], dtype=jnp.float32) / jnp.where(a > 0, T.sum(1), 1.0)
    order = jnp.argsort(jnp.where(a > 0, matched, jnp.inf))
    return jnp.zeros_like(T).at[order].set(_monotone(a[order], b))


def _step_size(lin, quad):
    """argmin over α ∈ [0, 1] of α lin + α² quad."""
    return jnp.where(
        quad > 0,
        jnp.clip(-lin / (2.0 * jnp.where(quad > 0, quad, 1.0)), 0.0, 1.0),
        jnp.where(quad + lin < 0, 1.0, 0.0),
    )


def _line_search(const, CTC, dT, dCTC, L=None):
    """argmin over α ∈ [0, 1] of F(T + α dT) = F(T) + α lin + α² quad (exact, square loss),
    F = GW² + <L, ·>."""
    quad = -2.0 * jnp.sum(dCTC * dT)
    lin = jnp.sum(const * dT) - 4.0 * jnp.sum(CTC * dT) + linear_part(L, dT)
    return _step_size(lin, quad), lin, quad


def _polish(C_e, C_a, T, a, b, L=None):
    """One Frank-Wolfe step from T towards `_sorted_vertex(T)`, with the exact line search
    (of GW² + <L, T> for a linear cost L); returns the new plan and its GW² (`gw_cost`'s, from
    the products the step computed).

    A Sinkhorn plan is a blurred vertex, and its last few tenths of a percent of GW² lie in
    choosing the vertex: the assignment that improves on T is better by only ~1e-3 of <∇, T>,
    below any affordable epsilon's resolution, but on smooth trajectories sorting T's matches
    finds it (the same <∇, P> as an exact assignment on the benchmark's pairs). The line search
    keeps T where P is no better. Products at full float32 precision: the step's gain is below
    tensor-core rounding.
    """
    P = _sorted_vertex(T, a, b)
    CTC = _sandwich(C_e, T, C_a, lax.Precision.HIGHEST)
    dT, dCTC = P - T, _sandwich(C_e, P, C_a, lax.Precision.HIGHEST) - CTC
    # As `_line_search`, without <const, dT>: zero for two plans of the same marginals, and in
    # float32 only their rounding (~1e-9 a row), which must not decide the step.
    alpha = _step_size(-4.0 * jnp.sum(CTC * dT) + linear_part(L, dT), -2.0 * jnp.sum(dCTC * dT))
    T = T + alpha * dT
    return T, _cost_given(C_e, C_a, T, CTC + alpha * dCTC)


def _finish(C_e, C_a, T, a, b, polish, L=None):
    """The returned plan (polished or not), its objective and linear term (`GWOutput`'s), and
    its marginal error."""
    T, gw2 = _polish(C_e, C_a, T, a, b, L) if polish else (T, gw_cost(C_e, C_a, T))
    linear = linear_part(L, T)
    return T, gw2 + linear, linear, jnp.max(jnp.abs(T.sum(1) - a)) + jnp.max(jnp.abs(T.sum(0) - b))


def _refine(T_c, a_blocks, b_blocks):
    """Spread each coarse entry T_c[I, J] over its k × k block of fine steps along the block's
    diagonal — forward in time, or backward where the coarse plan runs backward there (more mass
    on its anti-diagonal neighbours (I±1, J∓1) than on (I±1, J±1)) — with the fine masses of
    the block (a monotone coupling), so that the fine plan keeps the fine marginals exactly.
    Smooth trajectories match consecutive steps to consecutive steps; spreading a block's mass
    uniformly instead costs ~0.5 % GW² at T = 1000 (k = 8).
    """
    n_c, k = a_blocks.shape
    m_c = b_blocks.shape[0]
    P = jnp.pad(T_c, 1)
    forward = P[2:, 2:] + P[:-2, :-2] >= P[2:, :-2] + P[:-2, 2:]  # (n_c, m_c)
    a_c, b_c = a_blocks.sum(1, keepdims=True), b_blocks.sum(1, keepdims=True)
    u = a_blocks / jnp.where(a_c > 0, a_c, 1.0)  # (n_c, k), rows of zero mass stay zero
    v = b_blocks / jnp.where(b_c > 0, b_c, 1.0)
    fwd = _monotone(u[:, None], v[None, :])  # (n_c, m_c, k, k)
    bwd = _monotone(u[:, None], v[None, :, ::-1])[..., ::-1]
    plan = T_c[:, :, None, None] * jnp.where(forward[:, :, None, None], fwd, bwd)
    return plan.transpose(0, 2, 1, 3).reshape(n_c * k, m_c * k)


class _Carry(NamedTuple):
    T: jax.Array  # (n, m) current coupling
    CTC: jax.Array  # (n, m) C_e T C_a
    f: jax.Array  # (n,) Sinkhorn duals, warm start
    g: jax.Array  # (m,)
    cost: jax.Array  # () current objective
    rel_change: jax.Array
    gap: jax.Array
    n_iters: jax.Array
    done: jax.Array  # () bool, frozen


class _Options(NamedTuple):
    """`solve`'s settings, validated and with defaults filled in; the coarse solve of
    `coarsen > 1` runs with the same ones (unpolished)."""

    cg: bool
    max_iters: int
    sinkhorn_iters: int
    eps_init: jax.Array
    eps_final: jax.Array
    tol: float | jax.Array
    precision: lax.Precision | str
    sinkhorn: str
    kernel_dtype: jnp.dtype
    kernel_block: int
    polish: bool


def solve(
    C_expert: jax.Array,
    C_agent: jax.Array,
    *,
    a: Optional[jax.Array] = None,
    b: Optional[jax.Array] = None,
    method: str = "cg",
    max_iters: Optional[int] = None,
    sinkhorn_iters: Optional[int] = None,
    epsilon: float | jax.Array | None = None,
    epsilon_init: float | jax.Array | None = None,
    tol: float | jax.Array = 1e-6,
    precision: lax.Precision | str = lax.Precision.DEFAULT,
    sinkhorn: str = "kernel",
    kernel_dtype=jnp.float32,
    kernel_block: int = 25,
    coarsen: int = 1,
    polish: bool = True,
    starts: int = 1,
    linear_cost: Optional[jax.Array] = None,
) -> GWOutput:
    """Gromov-Wasserstein coupling between two metric-measure spaces (square loss).

    Args:
      C_expert: (n, n) symmetric distances of the expert's steps (e.g. `pairwise_distances`).
      C_agent: (m, m) symmetric distances of the agent's steps.
      a, b: (n,), (m,) marginals, non-negative, each summing to 1; zero mass marks padding.
        Default uniform over all steps.
      method: "cg" — conditional gradient (Frank-Wolfe) towards the unregularised GW. Its
        linear step is an entropic OT with a small epsilon, solved on the device by
        warm-started log-domain Sinkhorn and rounded onto the marginals. The first 3/4 of
        the budget anneal epsilon geometrically from `epsilon_init` to `epsilon` with full
        steps (this finds a good basin of the non-convex problem); the rest are
        Frank-Wolfe steps with the exact line search of the square loss.
        "entropic" — entropic GW by mirror descent (Peyré et al. 2016), as POT's
        `entropic_gromov_wasserstein`: each iteration replaces T by the Sinkhorn
        projection of the gradient at fixed `epsilon`.
      max_iters: outer iterations; default 40 ("cg") / 100 ("entropic").
      sinkhorn_iters: Sinkhorn iterations per outer iteration; default 50 / 30.
      epsilon: entropic regularisation, in units of the GW gradient (as POT; distances
        scaled to max 1 by `pairwise_distances`); default 1e-4 for "cg", 5e-3 for
        "entropic" (the paper's code).
      epsilon_init: "cg" only: the first step's epsilon; default 5e-3.
      tol: a problem is frozen once the relative change of its cost falls below `tol`.
      precision: matmul precision of the per-iteration products (DEFAULT lets GPUs use
        tensor cores); the returned cost is always recomputed at full float32 precision.
      sinkhorn: the linear step's Sinkhorn: "kernel" (scaling iterations on a stored
        `kernel_dtype` kernel, re-formed from the duals every `kernel_block` iterations: no
        exponentials per iteration; the same GW² as "log" to 1e-3 and 2.9× faster on 2 CPU cores
        at T=300) or "log" (log-sum-exp over G at every iteration). bfloat16 kernels cost ~5 % GW².
      coarsen: k > 1 solves the problem on every k-th step of both spaces (each carrying the
        mass of its block of k steps), then spreads the coarse plan over the fine steps along
        each block's diagonal (`_refine`). Each Sinkhorn iteration then reads k² times fewer
        kernel entries; on smooth trajectories the result is no worse (at T = 1000, k = 8
        with `epsilon=1e-5`, polished: 1.00000–1.00002 × POT's exact CG on 5 benchmark pairs,
        its local minimum; ~3× faster than k = 1 on 2 CPU cores, 20× on a GPU, unpolished).
        Not for spaces whose neighbouring steps are far apart: a block then is not one place
        (the main job's cartpole under random actions, every 4th step, T = 250: k = 2 costs 2 %
        GW² at the median, 42 % at worst; experiments/gw_loop_solver.py).
      polish: "cg" only: end with one Frank-Wolfe step towards the vertex that sorting the
        plan's matches gives (`_polish`; exact line search, so GW² never rises). On the
        benchmark's pairs at T = 1000 it takes the plan from 1.035 to 1.00000–1.00002 × POT's GW².
      starts: solve from the first `starts` of `starting_plans` (1: the independent plan a bᵀ
        only) and return the lowest GW² found, at `starts` × the cost. GW of a periodic
        trajectory (a gait) has a local minimum per phase alignment: the walker expert's GW² to
        the cheetah demo is 0.0276 from a bᵀ alone, 0.0233 with starts=5
        (experiments/gw_alignment.py --pair cheetah_walker --gw-starts 5).
      linear_cost: (n, m) L, or None: minimise GW²(T) + <L, T> (fused GW) instead of GW². Its
        gradient adds L to the linear step's and its term to the exact line search; under
        `coarsen` the coarse problem takes L at the coarse steps. E.g. w × `time_alignment_cost`.
    Returns:
      GWOutput; all fields are arrays, so the result can be vmapped. `cost` includes <L, T>.
    """
    if method not in _METHODS:
        raise ValueError(f"unknown GW method {method!r}; expected one of {_METHODS}")
    cg = method == "cg"
    max_iters = (40 if cg else 100) if max_iters is None else int(max_iters)
    sinkhorn_iters = (50 if cg else 30) if sinkhorn_iters is None else int(sinkhorn_iters)
    if max_iters < 1 or sinkhorn_iters < 1 or kernel_block < 1:
        raise ValueError("max_iters, sinkhorn_iters and kernel_block must be at least 1")
    if int(starts) != starts or starts < 1:
        raise ValueError(f"starts must be a positive integer, got {starts!r}")
    if int(coarsen) != coarsen or coarsen < 1:
        raise ValueError(f"coarsen must be a positive integer, got {coarsen!r}")
    if sinkhorn not in ("log", "kernel"):
        raise ValueError(f"unknown sinkhorn {sinkhorn!r}; expected 'log' or 'kernel'")
    eps_final = jnp.asarray((1e-4 if cg else 5e-3) if epsilon is None else epsilon, jnp.float32)
    eps_init = eps_final if not cg else jnp.asarray(5e-3 if epsilon_init is None else epsilon_init, jnp.float32)
    opts = _Options(cg, max_iters, sinkhorn_iters, eps_init, eps_final, tol, precision, sinkhorn, kernel_dtype,
                    kernel_block, cg and polish)

    C_e, C_a, a, b = _marginals(C_expert, C_agent, a, b)
    L = None
    if linear_cost is not None:
        chex.assert_shape(linear_cost, (a.shape[0], b.shape[0]))
        L = jnp.asarray(linear_cost, jnp.float32)
    if coarsen == 1:
        return _best_start(C_e, C_a, a, b, opts, starts, L)
    Ce_c, a_c, a_blocks, a_rep = _blocks(C_e, a, coarsen)
    Ca_c, b_c, b_blocks, b_rep = _blocks(C_a, b, coarsen)
    L_c = None
    if L is not None:
        L_c = jnp.pad(L, ((0, a_blocks.size - a.shape[0]), (0, b_blocks.size - b.shape[0])))[a_rep][:, b_rep]
    coarse = _best_start(Ce_c, Ca_c, a_c, b_c, opts._replace(polish=False), starts, L_c)
    T = _refine(coarse.coupling, a_blocks, b_blocks)[: a.shape[0], : b.shape[0]]
    T, cost, linear, marg_err = _finish(C_e, C_a, T, a, b, opts.polish, L)
    return coarse._replace(coupling=T, cost=cost, linear_term=linear, marginal_error=marg_err)


def starting_plans(a: jax.Array, b: jax.Array, count: int) -> jax.Array:
    """(count, n, m) plans with marginals a (n,), b (m,) to start `solve` from: the independent
    plan a bᵀ, then `count - 1` monotone ("time-aligned") plans, the k-th with the agent's steps
    rotated by k / (count - 1) of their number (a phase shift: the expert's first step is matched
    to the agent's step k m / (count - 1), its last steps wrap round to the agent's first)."""
    n, m = a.shape[0], b.shape[0]
    plans = [jnp.outer(a, b)]
    for k in range(count - 1):
        order = jnp.roll(jnp.arange(m), -((k * m) // (count - 1)))
        plans.append(jnp.zeros((n, m), jnp.float32).at[:, order].set(_monotone(a, b[order])))
    return jnp.stack(plans)


def _best_start(C_e, C_a, a, b, opts: _Options, starts: int, L=None) -> GWOutput:
    if starts == 1:
        return _solve(C_e, C_a, a, b, opts, L=L)
    outs = jax.vmap(lambda T0: _solve(C_e, C_a, a, b, opts, T0, L))(starting_plans(a, b, starts))
    best = jnp.argmin(outs.cost)
    return jax.tree.map(lambda x: x[best], outs)


def _solve(C_e, C_a, a, b, opts: _Options, T0=None, L=None) -> GWOutput:
    """`solve` at full resolution from plan T0 (default a bᵀ), with linear cost L (or None):
    the annealed Frank-Wolfe (or entropic) loop, then `_finish`."""
    cg, max_iters, sinkhorn_iters = opts.cg, opts.max_iters, opts.sinkhorn_iters
    eps_init, eps_final, precision = opts.eps_init, opts.eps_final, opts.precision
    const = _const_term(C_e, C_a, a, b)
    log_a = jnp.where(a > 0, jnp.log(jnp.where(a > 0, a, 1.0)), -jnp.inf)
    log_b = jnp.where(b > 0, jnp.log(jnp.where(b > 0, b, 1.0)), -jnp.inf)
    valid = (a > 0)[:, None] & (b > 0)[None, :]

    T0 = jnp.outer(a, b) if T0 is None else T0
    CTC0 = _sandwich(C_e, T0, C_a, precision)
    init = _Carry(
        T=T0,
        CTC=CTC0,
        f=jnp.where(a > 0, 0.0, -jnp.inf),
        g=jnp.where(b > 0, 0.0, -jnp.inf),
        cost=jnp.sum((const - 2.0 * CTC0) * T0) + linear_part(L, T0),
        rel_change=jnp.asarray(jnp.inf, jnp.float32),
        gap=jnp.asarray(jnp.inf, jnp.float32),
        n_iters=jnp.asarray(0, jnp.int32),
        done=jnp.asarray(False),
    )
    # Geometric schedule; the last quarter of the budget runs at the final epsilon.
    ramp = (3 * max_iters) // 4 if cg else 0
    decay = (eps_final / eps_init) ** (1.0 / max(ramp, 1))

    def step(c: _Carry, it):
        eps = jnp.maximum(eps_init * decay**it, eps_final)
        # ∇GW²(T), plus L; epsilon is in its units, as POT's entropic_gromov_wasserstein.
        grad = 2.0 * (const - 2.0 * c.CTC)
        grad = jnp.where(valid, grad if L is None else grad + L, 0.0)
        if opts.sinkhorn == "log":
            f, g, P = _sinkhorn(grad, log_a, log_b, c.f, c.g, eps, sinkhorn_iters)
        else:
            f, g, P = _sinkhorn_kernel(grad, a, b, log_a, c.f, c.g, eps, sinkhorn_iters, opts.kernel_block,
                                       opts.kernel_dtype)
        P = _round_to_marginals(jnp.where(valid, P, 0.0), a, b)
        CPC = _sandwich(C_e, P, C_a, precision)
        dT, dCTC = P - c.T, CPC - c.CTC
        if cg:
            alpha, lin, quad = _line_search(const, c.CTC, dT, dCTC, L)
            # The annealing phase takes full mirror-descent steps (α = 1).
            alpha = jnp.where(it >= ramp, alpha, 1.0)
            new_cost = c.cost + alpha * lin + alpha**2 * quad
        else:
            alpha = jnp.asarray(1.0, jnp.float32)
            new_cost = jnp.sum((const - 2.0 * CPC) * P) + linear_part(L, P)
        T = c.T + alpha * dT
        CTC = c.CTC + alpha * dCTC
        rel = jnp.abs(new_cost - c.cost) / jnp.maximum(jnp.abs(c.cost), 1e-12)
        gap = 0.5 * jnp.sum(grad * (c.T - P))
        new = _Carry(T, CTC, f, g, new_cost, rel, gap, c.n_iters + 1, (rel < opts.tol) & (it >= ramp))
        # Converged problems keep their state; their slot in a vmapped batch idles.
        frozen = jax.tree.map(lambda old, upd: jnp.where(c.done, old, upd), c, new)
        return frozen, None

    final, _ = lax.scan(step, init, jnp.arange(max_iters, dtype=jnp.float32))
    T, cost, linear, marg_err = _finish(C_e, C_a, _round_to_marginals(jnp.where(valid, final.T, 0.0), a, b), a,
                                        b, opts.polish, L)
    return GWOutput(
        coupling=T,
        cost=cost,
        n_iters=final.n_iters,
        rel_change=final.rel_change,
        gap=final.gap,
        marginal_error=marg_err,
        converged=final.done,
        linear_term=linear,
    )


def pseudo_rewards(
    C_expert: jax.Array,
    C_agent: jax.Array,
    coupling: jax.Array,
    a: Optional[jax.Array] = None,
    b: Optional[jax.Array] = None,
    linear_cost: Optional[jax.Array] = None,
) -> jax.Array:
    """GWIL pseudo-reward of every agent step (the paper's eq. (rew) without the T_A factor).

    r_j = -Σ_{i,i',j'} (C_e[i,i'] - C_a[j,j'])² θ[i,j] θ[i',j'], so Σ_j r_j = -GW²(θ); with the
    linear cost L of a fused solve, also -Σ_i L[i,j] θ[i,j], so Σ_j r_j = -GWOutput.cost.

    Args:
      C_expert: (n, n); C_agent: (m, m); coupling: (n, m) from `solve`.
      a, b: the marginals the coupling was solved with; only their zero entries are used
        (padded agent steps get reward 0). Default: the coupling's own marginals.
      linear_cost: (n, m), the `solve` call's, or None.
    Returns:
      (m,) float32 rewards, ≤ 0.
    """
    n, m = C_expert.shape[0], C_agent.shape[0]
    chex.assert_shape(coupling, (n, m))
    T = coupling.astype(jnp.float32)
    C_e, C_a = C_expert.astype(jnp.float32), C_agent.astype(jnp.float32)
    p, q = T.sum(1), T.sum(0)
    if a is not None:
        T = jnp.where((jnp.asarray(a) > 0)[:, None], T, 0.0)
    if b is not None:
        T = jnp.where((jnp.asarray(b) > 0)[None, :], T, 0.0)
    # Per column j: Σ_i T_ij [(C_e² p)_i + (C_a² q)_j] - 2 Σ_i T_ij (C_e T C_a)_ij.
    prod = _sandwich(C_e, T, C_a, lax.Precision.HIGHEST)
    per_pair = (_const_term(C_e, C_a, p, q) - 2.0 * prod) * T
    if linear_cost is not None:
        chex.assert_shape(linear_cost, (n, m))
        per_pair = per_pair + linear_cost.astype(jnp.float32) * T
    return -per_pair.sum(0)
