r"""Gradients through the adaptive Rodas4 solve (issue 19, item 1).

The adaptive loop (:mod:`jaxdelay.solver.adaptive`) is a while loop whose reverse mode goes
through equinox's checkpointed loop: every stage and Jacobian is recomputed on the way back,
and one gradient costs 12-45 forward runs after a 66-75 s compile (benchmarks/README.md). This
module differentiates the *same discrete solution* in two cheaper ways:

``gradient="replay"`` (reverse mode, the chosen path; :func:`replay_solve`)
    The adaptive solve runs once without gradient (every input ``stop_gradient``-ed): it fixes
    the accepted steps (start times, sizes, which steps end on a breakpoint), and its record is
    the solution. The reverse pass is the discrete adjoint of those steps, written out (a
    ``custom_vjp``): a loop over exactly the accepted steps, last first, that recomputes each
    Rodas4 step from its record row, takes its ``jax.vjp``, and scatters the cotangents of the
    delayed states into the record rows they were read from (rows of earlier steps, processed
    later in the sweep). Differentiating a ``lax.scan`` replay instead was measured and dropped:
    the transpose of its gathers from the carried record added a record-sized array every step
    (21x a forward run at 4096 ``max_steps``). The step-size controller carries no derivative
    (as in the adaptive loop); a step that ends on a breakpoint ``s_j + k tau`` ends there as a
    function of ``tau`` (as in the adaptive loop), so the derivative in ``tau`` is that of the
    discrete solution on the moving mesh. Memory: the record, ``O(max_steps n)``, and one
    step's VJP. A step's Jacobian is differentiated through the rank-``s`` cotangent of
    ``W = I / (gamma h) - J`` (:func:`_linearised`): 6 + 1 second-order directions instead of
    ``n + 1``.

``gradient="forward"`` (forward mode; :func:`adaptive_jacfwd`)
    The adaptive loop as a plain ``lax.while_loop`` (``loop_kind="lax"`` of
    :func:`~jaxdelay.solver.adaptive.adaptive_solve`), through which ``jax.jvp`` and
    ``jax.jacfwd`` push tangents for a few parameters. The controller's proposals are
    ``stop_gradient``-ed and the accept/reject decisions are booleans, so the derivative is the
    same discrete one as the replay's. It has no reverse mode.

``gradient="while"``
    Today's path: reverse mode through the checkpointed while loop (for comparisons).

The two first agree with each other to rounding and with central finite differences of the
adaptive loss to the finite differences' own error (``tests/test_adaptive_gradient.py``,
``benchmarks/adaptive_gradient.py``: on the paper PID loop the replay costs 6-8 forward runs,
today's path 3.6 times more, forward mode with 10 tangents about 190).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from .adaptive import adaptive_solve, next_breakpoint
from .history import ConstantHistory
from .rodas4 import RODAS4, RosenbrockTableau, rosenbrock_step, stage_times
from .solution import RESULTS, DenseSolution, Solution
from .solve_dde import _check_adaptive_options, _check_inputs, _floats_to_arrays

__all__ = [
    "GRADIENTS",
    "adaptive_jacfwd",
    "adaptive_loss_and_grad",
    "replay_solve",
    "solve_adaptive",
]

#: the ways :func:`solve_adaptive` can be differentiated
GRADIENTS = ("replay", "forward", "while")

# a step of the adaptive loop ends on its next breakpoint when the (delay-capped) proposal
# reaches it within a relative 1e-8; an uncut step therefore stops short of it by more than
# 1e-8 h, and half that separates the two kinds of recorded step
_ON_BREAKPOINT = 1.0 - 5e-9


def _no_grad(tree):
    """``tree`` with every inexact array leaf ``stop_gradient``-ed (other leaves kept)."""
    return jax.tree_util.tree_map(
        lambda leaf: jax.lax.stop_gradient(leaf) if eqx.is_inexact_array(leaf) else leaf, tree
    )


_PAD = (jnp.inf, 1.0, 0.0, 0.0, 0.0, 0.0)  # an unused record row: t_start, h, x0, x1, k1, k2


def _write(arrays, i, go, row):
    """The record ``arrays`` (``DenseSolution.arrays()``) with row ``i`` set to ``row`` where
    ``go``, else to the padding, followed by an ``optimization_barrier``."""
    # no read of the buffers here: a read of row i before the update, or a gather fused into
    # it, makes XLA copy the whole buffer every iteration (100 us per step at 4096 steps)
    arrays = tuple(
        jax.lax.dynamic_update_index_in_dim(buf, jnp.where(go, value, padding), i, 0)
        for buf, value, padding in zip(arrays, row, _PAD, strict=True)
    )
    return jax.lax.optimization_barrier(arrays)


class _Mesh(eqx.Module):
    """The accepted steps, without gradient: per step whether it is one (``go``), whether it
    ends on a breakpoint (``on_bp``) that is a declared jump (``is_jump``), its recorded size
    ``h`` and the record rows holding its stages' delayed times (``rows``, ``(S, s)``)."""

    go: jax.Array
    on_bp: jax.Array
    is_jump: jax.Array
    h: jax.Array
    rows: jax.Array
    num_steps: jax.Array
    sources: jax.Array
    source_is_jump: jax.Array
    #: the adaptive solve's own record (its arrays, t_final, x_final), the primal output when
    #: the steps are not recomputed; None when they are
    given: tuple | None


def _stage_inputs(problem, t, record, rows, count, mesh, i, *, t0, t1, tableau):
    """Step ``i``'s size, end, stage times and delayed states (read from ``record`` at
    ``rows``, with ``count`` steps accepted before it)."""
    vector_field, past, args, tau = problem
    dtype = t.dtype
    # the breakpoint again, as a function of tau (its k without gradient, as in the loop)
    next_bp, _ = next_breakpoint(t, t1, tau, mesh.sources, mesh.source_is_jump)
    h = jnp.where(mesh.on_bp[i], next_bp - t, mesh.h[i])
    end = jnp.where(mesh.on_bp[i], next_bp, t + mesh.h[i])
    end_value = jax.lax.stop_gradient(end)
    below = jnp.nextafter(end_value, jnp.asarray(-jnp.inf, dtype)) - end_value
    end_time = jnp.where(mesh.is_jump[i], end + below, end)
    times = stage_times(tableau, t, h, end_time)
    dense = DenseSolution(*record, num_steps=count)

    def lookup(s, j):
        return dense.delayed_state(s, past, t0, j)

    s0 = times[0] - tau
    _, dxd0 = jax.jvp(lambda s: lookup(s, rows[0]), (s0,), (jnp.ones_like(s0),))
    xds = jax.vmap(lookup)(times - tau, rows)
    return h, end, end_time, xds, dxd0


#: differentiate a step's Jacobian through its rank-s cotangent (see _linearised); False: the
#: plain reverse mode of all n + 1 directional derivatives (read when solve_adaptive or
#: replay_solve is called; for comparisons)
LOW_RANK_JACOBIAN_VJP = True


def _tangents(inputs, directions):
    """``f(t, x, x_d)`` and its derivatives along ``directions`` ``(m, n + 1)`` (in ``x`` and
    ``t``; the delayed state moves with ``t`` by its slope ``dxd0``, not with ``x``, except for
    ``tau == 0``, the ODE ``x' = f(t, x, x)``, as in the adaptive loop)."""
    problem, t, x, xd0, dxd0 = inputs
    vector_field, past, args, tau = problem
    n = x.shape[0]
    no_delay = tau == 0.0

    def f_of_state_time(z, tt):
        xd = jnp.where(no_delay, z, xd0 + (tt - t) * dxd0)
        return vector_field(tt, z, xd, args)

    f0s, tangents = jax.vmap(lambda v: jax.jvp(f_of_state_time, (x, t), (v[:n], v[n])))(directions)
    return f0s[0], tangents


@eqx.filter_custom_vjp
def _linearised(inputs, rank):
    """``(f0, df/dx, f_t)`` at a step's start (``inputs = (problem, t, x, xd0, dxd0)``), with a
    VJP that differentiates ``rank`` directional derivatives instead of ``n + 1``.

    The Jacobian enters a Rosenbrock step only through ``W = I / (gamma h) - J``, whose
    cotangent from the ``s`` linear solves ``W U_i = r_i`` is ``-sum_i (W^-T dU_i) U_i^T``: of
    rank ``<= s`` (6 for Rodas4). With its singular value decomposition ``sum_k s_k u_k v_k^T``,
    ``<J_bar, J> = sum_k s_k u_k^T J v_k``: ``s`` Jacobian-vector products (plus ``f_t``'s) to
    differentiate, not the ``n + 1`` of the whole Jacobian (16 for the paper loop).
    """
    n = inputs[2].shape[0]
    f0, tangents = _tangents(inputs, jnp.eye(n + 1, dtype=inputs[2].dtype))
    return f0, tangents[:n].T, tangents[n]


@_linearised.def_fwd
def _linearised_fwd(perturbed, inputs, rank):
    return _linearised.fn(inputs, rank), None


@_linearised.def_bwd
def _linearised_bwd(residuals, grad_obj, perturbed, inputs, rank):
    x = inputs[2]
    n, dtype = x.shape[0], x.dtype
    f0_bar, jac_bar, ft_bar = (
        jnp.zeros(shape, dtype) if g is None else g
        for g, shape in zip(grad_obj, ((n,), (n, n), (n,)), strict=True)
    )
    u, sv, vt = jnp.linalg.svd(jac_bar)
    # directions: v_k in x (k < rank), then t; weights: s_k u_k, then f_t's cotangent
    directions = jnp.concatenate(
        [
            jnp.concatenate([vt[:rank], jnp.zeros((rank, 1), dtype)], axis=1),
            jnp.zeros((1, n + 1), dtype).at[0, n].set(1.0),
        ]
    )
    weights = jnp.concatenate([(u[:, :rank] * sv[:rank]).T, ft_bar[None]])

    def scalar(inputs):
        f0, tangents = _tangents(inputs, directions)
        return jnp.vdot(f0_bar, f0) + jnp.vdot(weights, tangents)

    diff, static = eqx.partition(inputs, eqx.is_inexact_array)
    grads = jax.grad(lambda d: scalar(eqx.combine(d, static)))(diff)
    return grads


def _core(problem, t, x, h, end_time, xds, dxd0, *, tableau, low_rank=True):
    """One Rodas4 step with its delayed states given: ``(x_new, k1, k2)``."""
    vector_field, past, args, tau = problem
    n = x.shape[0]
    no_delay = tau == 0.0
    stages = tableau.c.shape[0]
    if low_rank and n > stages + 1:
        f0, jac, f_t = _linearised((problem, t, x, xds[0], dxd0), stages)
    else:
        f0, tangents = _tangents((problem, t, x, xds[0], dxd0), jnp.eye(n + 1, dtype=x.dtype))
        f0, jac, f_t = f0, tangents[:n].T, tangents[n]

    def stage_field(i, ts, xs):
        return vector_field(ts, xs, jnp.where(no_delay, xs, xds[i]), args)

    step = rosenbrock_step(tableau, stage_field, t, x, h, jac, f0, f_t, end_time)
    return step.x_new, step.k1, step.k2


def _replay_forward(problem, mesh, *, t0, t1, tableau, low_rank):
    vector_field, past, args, tau = problem
    dtype = jnp.result_type(tau)
    x0 = jnp.asarray(past(jnp.asarray(t0, dtype)), dtype)
    n = x0.shape[0]
    size = mesh.go.shape[0]
    kw = dict(t0=t0, t1=t1, tableau=tableau)

    def body(i, carry):
        t, x, record, pending = carry
        # the previous step is written first and only then is the record read (every read of
        # this step comes after the only write, so XLA updates the carried buffers in place)
        record = _write(record, jnp.maximum(i - 1, 0), pending[0], pending[1:])
        h, end, end_time, xds, dxd0 = _stage_inputs(
            problem, t, record, mesh.rows[i], i, mesh, i, **kw
        )
        x_new, k1, k2 = _core(problem, t, x, h, end_time, xds, dxd0, tableau=tableau,
                              low_rank=low_rank)  # fmt: skip
        pending = (jnp.asarray(True), t, h, x, x_new, k1, k2)
        return end, x_new, record, pending

    zero = jnp.zeros(n, dtype)
    t_init = jnp.asarray(t0, dtype)
    pending = (jnp.asarray(False), t_init, jnp.ones((), dtype), zero, zero, zero, zero)
    init = (t_init, x0, DenseSolution.empty(size, n, dtype).arrays(), pending)
    # exactly the accepted steps: a loop of dynamic length (this function is never
    # differentiated by JAX, its adjoint is _replay_bwd), so no padded iteration costs anything
    t_final, x_final, record, pending = jax.lax.fori_loop(0, mesh.num_steps, body, init)
    last = jnp.maximum(mesh.num_steps - 1, 0)
    record = _write(record, last, pending[0], pending[1:])
    return record, t_final, x_final


def _replay_primal(problem, mesh, t0, t1, tableau, low_rank):
    if mesh.given is not None:
        # the adaptive solve computed exactly these steps at these parameters: its record is
        # the solution, and only the adjoint needs the steps again
        return mesh.given
    return _replay_forward(problem, mesh, t0=t0, t1=t1, tableau=tableau, low_rank=low_rank)


@eqx.filter_custom_vjp
def _replay(problem, mesh, t0, t1, tableau, low_rank):
    return _replay_primal(problem, mesh, t0, t1, tableau, low_rank)


@_replay.def_fwd
def _replay_fwd(perturbed, problem, mesh, t0, t1, tableau, low_rank):
    out = _replay_primal(problem, mesh, t0, t1, tableau, low_rank)
    # the record is its own residual: step i starts from row i (t_start, x0), and reads rows < i
    return out, out[0]


@_replay.def_bwd
def _replay_bwd(record, grad_obj, perturbed, problem, mesh, t0, t1, tableau, low_rank):
    """The discrete adjoint, step by step in reverse: each step's VJP (its Rodas4 step
    recomputed from its record row), with the delayed states' cotangents scattered into the
    record's rows they were read from (a read of step i reaches only rows < i, processed later
    in the reverse sweep). Written by hand instead of differentiating the scan: the transpose of
    the scan's gathers from its carried record added a record-sized array every step."""
    diff, static = eqx.partition(problem, eqx.is_inexact_array)
    ct_record, ct_t_final, ct_x_final = grad_obj
    dtype = record[0].dtype
    size, n = record[2].shape
    ct_record = tuple(
        jnp.zeros_like(r) if c is None else c for r, c in zip(record, ct_record, strict=True)
    )
    ct_t = jnp.zeros((), dtype) if ct_t_final is None else ct_t_final
    ct_x = jnp.zeros((n,), dtype) if ct_x_final is None else ct_x_final
    kw = dict(t0=t0, t1=t1, tableau=tableau)

    def step(d, t, x, gathered, i):
        problem_i = eqx.combine(d, static)
        h, end, end_time, xds, dxd0 = _stage_inputs(
            problem_i, t, gathered, jnp.arange(gathered[0].shape[0]), i, mesh, i, **kw
        )
        x_new, k1, k2 = _core(problem_i, t, x, h, end_time, xds, dxd0, tableau=tableau,
                              low_rank=low_rank)  # fmt: skip
        return end, x_new, (t, h, x, x_new, k1, k2)

    def body(k, carry):
        ct_t, ct_x, ct_record, ct_diff, pending = carry
        i = mesh.num_steps - 1 - k  # the accepted steps, last first
        # the previous (later) step's cotangents of the rows it read are added first, and only
        # then is row i read: every read after the only update, so XLA updates in place
        ct_record = tuple(
            c.at[pending[0]].add(g) for c, g in zip(ct_record, pending[1], strict=True)
        )
        ct_record = jax.lax.optimization_barrier(ct_record)
        rows = mesh.rows[i]
        gathered = tuple(r[rows] for r in record)
        primal = (diff, record[0][i], record[2][i], gathered)
        _, vjp = jax.vjp(lambda d, t, x, g: step(d, t, x, g, i), *primal)
        ct_row = tuple(c[i] for c in ct_record)
        ct_d, ct_ti, ct_xi, ct_g = vjp((ct_t, ct_x, ct_row))
        ct_diff = jax.tree_util.tree_map(jnp.add, ct_diff, ct_d)
        return ct_ti, ct_xi, ct_record, ct_diff, (rows, ct_g)

    s_rows = mesh.rows.shape[1]
    no_rows = (
        jnp.zeros((s_rows,), mesh.rows.dtype),
        tuple(jnp.zeros((s_rows,) + r.shape[1:], dtype) for r in record),
    )
    ct_diff = jax.tree_util.tree_map(jnp.zeros_like, diff)
    init = (ct_t, ct_x, ct_record, ct_diff, no_rows)
    ct_t, ct_x, _, ct_diff, _ = jax.lax.fori_loop(0, mesh.num_steps, body, init)
    # x(t0) = past(t0)
    _, vjp_past = jax.vjp(
        lambda d: jnp.asarray(eqx.combine(d, static)[1](jnp.asarray(t0, dtype)), dtype), diff
    )
    (ct_past,) = vjp_past(ct_x)
    return jax.tree_util.tree_map(jnp.add, ct_diff, ct_past)


def replay_solve(
    vector_field: Callable,
    past: Callable,
    tau,
    args,
    mesh: DenseSolution,
    *,
    t0: float,
    t1: float,
    jump_times,
    tableau: RosenbrockTableau = RODAS4,
    recompute: bool = True,
) -> tuple[DenseSolution, jax.Array, jax.Array]:
    """Re-run Rodas4 over the accepted steps of ``mesh``; ``(dense, t_final, x_final)``.

    ``mesh``: the :class:`DenseSolution` of an adaptive solve of the same problem (only its
    ``t_start``, ``h`` and ``num_steps`` are read, without gradient). The result is that solve's
    dense solution again (equal to rounding), now a differentiable function, in reverse mode,
    of ``tau`` and of the arrays in ``vector_field``, ``past`` and ``args``: a ``lax.scan`` of
    ``mesh``'s ``max_steps`` iterations (those past the last accepted step compute nothing),
    with its discrete adjoint written out (a reverse ``lax.scan`` of per-step VJPs, each step
    recomputed from the stored record: memory is the record, ``O(max_steps n)``). No forward
    mode (a ``custom_vjp``). Call it inside ``jit``.

    ``recompute=False``: ``mesh`` is the adaptive solve's record *at these very arguments*; it
    is returned as the solution (bit for bit the adaptive one), and only the adjoint runs the
    steps again (what :func:`solve_adaptive` does: a forward loop fewer). ``recompute=True``
    runs the steps of ``mesh`` at the given arguments (the discrete solution on a frozen mesh,
    for other arguments than the mesh's).
    """
    dtype = jnp.result_type(tau)
    size = mesh.t_start.shape[0]
    t1a = jnp.asarray(t1, dtype)
    sources = jnp.concatenate(
        [jnp.asarray(t0, dtype)[None], jnp.asarray(jump_times, dtype).reshape(-1)]
    )
    source_is_jump = jnp.arange(sources.shape[0]) > 0
    # --- the mesh, without gradient: which steps end on a breakpoint, and where each stage's
    # delayed time lies (the adaptive loop's searches, done once for all steps on the final
    # record, each clamped to the steps accepted before it, as the loop's record was then)
    mt = jax.lax.stop_gradient(mesh.t_start)
    mh = jax.lax.stop_gradient(mesh.h)
    num = jax.lax.stop_gradient(mesh.num_steps)
    tau_p = jax.lax.stop_gradient(tau)
    index = jnp.arange(size)
    active = index < num
    t_safe = jnp.where(active, mt, t1a)
    h_safe = jnp.where(active, mh, 1.0)
    bp, bp_jump = jax.vmap(lambda t: next_breakpoint(t, t1a, tau_p, sources, source_is_jump))(
        t_safe
    )
    on_bp = active & (h_safe >= (bp - t_safe) * _ON_BREAKPOINT)
    is_jump = on_bp & bp_jump
    t_end = jnp.where(on_bp, bp, t_safe + h_safe)
    ulp = jnp.nextafter(t_end, jnp.asarray(-jnp.inf, dtype)) - t_end
    end_stage = jnp.where(is_jump, t_end + ulp, t_end)
    h_used = jnp.where(on_bp, bp - t_safe, h_safe)
    query = jax.vmap(lambda t, h, e: stage_times(tableau, t, h, e))(t_safe, h_used, end_stage)
    rows = DenseSolution.step_of(mesh, query - tau_p)  # (size, s)
    rows = jnp.clip(rows, 0, jnp.maximum(index - 1, 0)[:, None])
    info = _Mesh(go=active, on_bp=on_bp, is_jump=is_jump, h=h_safe, rows=rows, num_steps=num,
                 sources=sources, source_is_jump=source_is_jump, given=None)  # fmt: skip
    if not recompute:
        last = jnp.maximum(num - 1, 0)
        record = jax.lax.stop_gradient(mesh.arrays())
        x_first = jnp.asarray(past(jnp.asarray(t0, dtype)), dtype)
        t_final = jnp.where(num > 0, mt[last] + mh[last], jnp.asarray(t0, dtype))
        x_final = jnp.where(num > 0, record[3][last], jax.lax.stop_gradient(x_first))
        info = eqx.tree_at(lambda m: m.given, info, (record, t_final, x_final),
                           is_leaf=lambda x: x is None)  # fmt: skip
    record, t_final, x_final = _replay(
        (vector_field, past, args, tau), info, t0, t1a, tableau, LOW_RANK_JACOBIAN_VJP
    )
    return DenseSolution(*record, num_steps=num), t_final, x_final


def solve_adaptive(
    vector_field: Callable,
    history,
    tau,
    t1: float,
    *,
    saveat,
    args=None,
    rtol=None,
    atol=None,
    jump_times=(),
    max_steps: int = 4096,
    dt0: float | None = None,
    t0: float = 0.0,
    max_delay: float | None = None,
    gradient: str = "replay",
) -> Solution:
    """The adaptive Rodas4 solve of :func:`~jaxdelay.solve_dde` (``dt=None``) at ``saveat``,
    differentiable by ``gradient`` (one of :data:`GRADIENTS`, see the module docstring).

    Same arguments and the same solution as ``solve_dde(..., dt=None, saveat=saveat,
    throw=False)`` (to rounding: ``"replay"`` recomputes the accepted steps), whose
    :class:`~jaxdelay.solver.Solution` it returns; ``saveat`` is required. Differentiate it with
    ``jax.grad``/``jax.vjp`` for ``"replay"`` and ``"while"``, with ``jax.jvp``/``jax.jacfwd``
    for ``"forward"`` (:func:`adaptive_loss_and_grad` picks the right one). A saved time past
    the last accepted step (a failed solve: see ``result``) is NaN; nothing is raised.
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}.")
    t0, t1, _, max_delay, n, dtype = _check_inputs(
        vector_field, history, tau, t1, None, args, None, t0, max_delay
    )
    rtol, atol = _check_adaptive_options(rtol, atol, saveat, jump_times, max_steps, dt0, t0, t1)
    past = history if callable(history) else ConstantHistory(jnp.asarray(history, dtype))
    return _solve(
        vector_field,
        past,
        jnp.asarray(tau, dtype),
        _floats_to_arrays(args),
        jnp.asarray(rtol, dtype),
        jnp.asarray(atol, dtype),
        jnp.asarray(jump_times, dtype).reshape(-1),
        jnp.asarray(saveat, dtype),
        None if dt0 is None else jnp.asarray(dt0, dtype),
        t0=t0,
        t1=t1,
        max_steps=max_steps,
        max_delay=max_delay,
        gradient=gradient,
        low_rank=LOW_RANK_JACOBIAN_VJP,
    )


@eqx.filter_jit
def _solve(
    vector_field, past, tau, args, rtol, atol, jump_times, saveat, dt0, *,
    t0, t1, max_steps, max_delay, gradient, low_rank,
):  # fmt: skip
    if max_delay is None:
        tau_ok, tau_c = tau >= 0.0, jnp.maximum(tau, 0.0)
    else:
        tau_ok = (tau >= 0.0) & (tau <= max_delay)
        tau_c = jnp.clip(tau, 0.0, max_delay)
    common = dict(
        t0=t0, t1=t1, rtol=rtol, atol=atol, jump_times=jump_times, max_steps=max_steps, dt0=dt0
    )
    if gradient == "replay":
        # the mesh: the adaptive loop with no derivative to carry (a plain while loop)
        out = adaptive_solve(
            _no_grad(vector_field), _no_grad(past), jax.lax.stop_gradient(tau_c),
            _no_grad(args), loop_kind="lax", **common,
        )  # fmt: skip
        dense, t_final, _ = replay_solve(
            vector_field, past, tau_c, args, out.dense, t0=t0, t1=t1, jump_times=jump_times,
            recompute=False,
        )  # fmt: skip
    else:
        kind = "lax" if gradient == "forward" else "checkpointed"
        out = adaptive_solve(vector_field, past, tau_c, args, loop_kind=kind, **common)
        dense, t_final = out.dense, out.t_final
    x_first = jnp.asarray(past(jnp.asarray(t0, tau.dtype)), tau.dtype)
    xs = jnp.where(dense.num_steps > 0, dense.evaluate(saveat), x_first[None, :])
    reached = saveat <= jax.lax.stop_gradient(t_final)
    xs = jnp.where(reached[:, None], xs, jnp.nan)
    result = out.result | jnp.where(tau_ok, 0, RESULTS.DELAY_OUT_OF_RANGE)
    return Solution(
        ts=saveat,
        xs=xs,
        result=result.astype(jnp.int32),
        divergence_time=out.divergence_time,
        tau=tau_c,
        num_steps=dense.num_steps,
        num_rejected=out.num_rejected,
        dense=dense,
    )


def adaptive_jacfwd(fn: Callable, params):
    """``(fn(params), d fn / d params)`` by forward mode: one ``jax.jvp`` per scalar of the
    ``params`` pytree, batched by ``vmap`` (for ``fn`` built on ``solve_adaptive(...,
    gradient="forward")``; any scalar ``fn``). The gradient has ``params``' structure."""
    flat, unravel = _ravel(params)

    def pushed(v):
        return jax.jvp(lambda p: fn(unravel(p)), (flat,), (v,))

    values, derivatives = jax.vmap(pushed)(jnp.eye(flat.shape[0], dtype=flat.dtype))
    return values[0], unravel(derivatives)


def _ravel(params):
    from jax.flatten_util import ravel_pytree

    return ravel_pytree(params)


def adaptive_loss_and_grad(loss: Callable, params, *, gradient: str = "replay"):
    """``(loss(params, gradient), d loss / d params)`` for a scalar ``loss`` that solves with
    ``solve_adaptive(..., gradient=gradient)``: reverse mode (``jax.value_and_grad``) for
    ``"replay"`` and ``"while"``, forward mode (:func:`adaptive_jacfwd`) for ``"forward"``.

    ``loss(params, gradient)`` receives the ``gradient`` name to pass on to
    :func:`solve_adaptive`. Jit the call (or the function that makes it) for speed.
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}.")
    if gradient == "forward":
        return adaptive_jacfwd(lambda p: loss(p, gradient), params)
    return jax.value_and_grad(lambda p: loss(p, gradient))(params)
