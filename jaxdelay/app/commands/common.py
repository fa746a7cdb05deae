"""Pieces the commands share: the design problem of a configuration (its ``[objective]`` mapped to
the typed loss terms of :mod:`jaxdelay.design`), the learning and evaluation stages, gain sets by
name (each a :class:`~jaxdelay.control.DelayedPD`), and the tables every report has."""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.app.config import Config, ConfigError, ObjectiveConfig
from jaxdelay.app.robot import Robot, build_robot
from jaxdelay.app.run_directory import RunDir, log
from jaxdelay.control import DelayedPD, eq19_gains
from jaxdelay.design import (
    FTS_BANDWIDTH,
    AbscissaHinge,
    DesignProblem,
    Effort,
    FTSMargin,
    Theorem1Margin,
    Tracking,
    VoltageExcess,
    learn,
    parametrization_from_name,
)
from jaxdelay.design.sweep import bucket_size, delay_sweep
from jaxdelay.document import Table
from jaxdelay.io import DamagedFileError, read_npz
from jaxdelay.loop.linearization import linearize
from jaxdelay.optimize.adam import verify_checkpoint
from jaxdelay.paper.model_stability_section import gains_table
from jaxdelay.paper.references import HORIZON, paper_reference
from jaxdelay.solver.memory import (
    MAX_FIXED_STEPS,
    fixed_step_estimate,
    fixed_step_grid,
    memory_limit,
    ring_size,
)
from jaxdelay.solver.memory import check_memory as check_solve_memory
from jaxdelay.stability import M2, SupNorm, spectral_abscissa, state_weight

#: per-joint metrics of :meth:`PDDesign.metrics` ((n,) each) and loop-wide ones (scalars)
PER_JOINT = ("tracking", "effort", "voltage")
LOOP_WIDE = ("abscissa", "theorem1_lambda_max", "theorem1_margin", "theorem1_horizon")
#: the names of the two gain sets every command compares
FORMULA, LEARNED = "eq. (19)", "learned"

#: ``[objective]`` weight key -> its typed loss term (the one place where config names meet the
#: design layer; the config refuses any other key). Every term is in the problem, weight 0
#: where unused, so that the metrics (Theorem 1's alpha, beta) do not depend on the weights.
TERMS = {
    "tracking": lambda o, amp: Tracking(amp, o.tracking),
    "effort": lambda o, amp: Effort(o.u_scale, o.effort),
    "voltage": lambda o, amp: VoltageExcess(o.u_max, o.voltage),
    "abscissa": lambda o, amp: AbscissaHinge(o.abscissa_target, o.abscissa, o.N),
    "theorem1": lambda o, amp: Theorem1Margin(o.alpha, o.beta, o.t_final, o.theorem1),
    "fts": lambda o, amp: FTSMargin(
        o.alpha,
        o.beta,
        o.fts_target,
        state_weight(jnp.asarray(amp), FTS_BANDWIDTH),
        o.fts,
        norm=SupNorm() if o.fts_norm == "sup" else M2(),
        sharpness=o.fts_sharpness or None,
    ),
}


def objective_terms(o: ObjectiveConfig, amplitude) -> tuple:
    """The loss terms of ``[objective]`` (see :data:`TERMS`)."""
    if not any(getattr(o, name) > 0 for name in TERMS):
        raise ConfigError(
            f"config key 'objective': at least one of {['objective.' + t for t in TERMS]} must "
            "be > 0"
        )
    return tuple(build(o, np.asarray(amplitude, float)) for build in TERMS.values())


@dataclass(frozen=True, eq=False)
class Problem:
    """A configuration with its robot built (and checked) before any output is written."""

    config: Config
    robot: Robot

    @classmethod
    def of(cls, config: Config) -> Problem:
        return cls(config, build_robot(config.robot))

    def reference(self, name: str):
        return paper_reference(name, self.robot.plant, self.robot.q0, self.robot.amplitude)

    def design(self, reference: str, t1=None, dt=None, max_delay=None) -> DesignProblem:
        """The design problem of ``[problem]`` and ``[objective]`` on ``reference``."""
        p, o = self.config.problem, self.config.objective
        return DesignProblem(
            self.robot.plant,
            self.reference(reference),
            p.tau,
            p.t1 if t1 is None else t1,
            p.dt if dt is None else dt,
            objective_terms(o, self.robot.amplitude),
            N=o.N,
            max_delay=max_delay,
        )

    def formula_gains(self) -> DelayedPD:
        """Eq. (19) at ``q0`` (H_ii of the robot there, ``problem.omega0``; Kv clipped at 0)."""
        H = self.robot.plant.chain.inertia_matrix(self.robot.q0)
        Kp, Kv = eq19_gains(jnp.diag(H), self.robot.plant.motors, self.config.problem.omega0)
        return DelayedPD(jnp.asarray(Kp), jnp.asarray(Kv))

    def start_gains(self, formula: DelayedPD) -> DelayedPD:
        """The optimiser's start: eq. (19)'s Kp with Kv = td_init Kp (eq. 19's Kv is 0)."""
        return DelayedPD(formula.Kp, self.config.optimize.td_init * formula.Kp)


def _simulations(config: Config, command: str) -> list[tuple]:
    """The fixed-step simulations ``command`` runs, the largest batch of each:
    ``(what, keys, t1, t1 key, dt, dt key, max_delay, batch, reverse mode)``."""
    p, s, c = config.problem, config.sweep, config.compare
    devices = len(jax.devices())

    def per_device(size):  # the sweeps pad a batch to a power of two and split it over devices
        return bucket_size(size, devices) // devices

    train = ("problem.t1", p.t1, "problem.dt", p.dt)
    if command == "optimize":
        return [
            ("training simulation", ["problem.tau"], *train, p.tau, 1, True),
            ("evaluation", ["problem.tau"], "problem.t1", p.t1, "problem.eval_dt", p.eval_dt,
             p.tau, 2, False),
        ]  # fmt: skip
    if command == "compare":
        delay = max(p.tau, c.sweep_tau_max)
        sims = [
            ("training simulation", ["problem.tau", "compare.sweep_tau_max"], *train, delay, 1,
             True),
            ("delay sweep", ["compare.sweep_num", "compare.sweep_tau_max"], *train, delay,
             per_device(c.sweep_num), False),
        ]  # fmt: skip
        for ref in c.references:
            horizon = f"the {ref!r} horizon"
            sims.append((f"evaluation on {ref!r}", ["compare.references", "problem.tau"], horizon,
                         HORIZON[ref], "problem.eval_dt", p.eval_dt, p.tau, 2, False))  # fmt: skip
        return sims
    if command == "sweep":
        sweep = ("sweep.t1", s.t1, "sweep.dt", s.dt, max(s.tau_max, p.tau))
        sims = [("delay sweep", ["sweep.chunk", "sweep.tau_max"], *sweep,
                 per_device(min(s.chunk, s.num)), False)]  # fmt: skip
        if s.reoptimize:
            sims.append(("re-optimisation", ["sweep.reoptimize", "sweep.tau_max"], *sweep,
                         per_device(s.reoptimize), True))  # fmt: skip
        return sims
    return []


def check_memory(problem: Problem, command: str) -> None:
    """Refuse, before the run directory is made, a run whose step count overflows or whose largest
    simulation would not fit in memory (:mod:`jaxdelay.solver.memory`: the bound and how to set
    it), naming the config keys and the estimate. The library checks each solve too, but only
    one at a time: the batches of a vmapped sweep are counted here."""
    memory_limit()  # a malformed JAXDELAY_MEMORY_LIMIT is reported as itself
    ny, nj = 2 * problem.robot.n, problem.robot.n  # the delayed PD adds no controller state
    for what, keys, t1_key, t1, dt_key, dt, delay, batch, reverse in _simulations(
        problem.config, command
    ):
        n_steps, h = fixed_step_grid(0.0, t1, dt)
        if n_steps > MAX_FIXED_STEPS:
            raise ConfigError(
                f"config key {dt_key!r}: {dt:g} s gives {n_steps} steps over {t1_key} = {t1:g} s; "
                f"at most {MAX_FIXED_STEPS} steps fit the solver's int32 step index"
            )
        # words per saved time beyond the solver's, checked against XLA's memory analysis of
        # the paper robot's programs at 1e6 and 4e6 steps: an evaluation keeps the Simulation
        # and the metrics' per-joint series (69 words per time in all, estimate 71); training
        # fuses them away (33 words per step, estimate 42 with the reverse-mode checkpoints)
        per_point = 0 if reverse else ny + 8 * nj
        m = ring_size(delay, t1, h)
        estimate = fixed_step_estimate(
            ny, n_steps, m, batch=batch, reverse=reverse, per_point=per_point
        )
        names = ", ".join(repr(k) for k in dict.fromkeys([t1_key, dt_key, *keys]) if "." in k)
        mode = ", reverse mode" if reverse else ""
        try:
            check_solve_memory(
                estimate,
                f"the {what} ({n_steps} steps of {h:g} s over {t1:g} s, state size {ny}{mode})",
            )
        except ValueError as e:
            raise ConfigError(f"config keys {names}: {e}") from None


#: the search for a stable start: omega0 divided by SEARCH_FACTOR up to SEARCH_TRIES times (down
#: to 1/4096 of the configured one) until the loop is stable, then bisection on log omega0 until
#: the bracket [stable, unstable] is narrower than BISECTION_RATIO: about 9 abscissas in all
SEARCH_FACTOR, SEARCH_TRIES, BISECTION_RATIO = 4.0, 6, 1.02


@dataclass(frozen=True, eq=False)
class SafeStart:
    """The optimiser's start (:func:`safe_start`).

    Attributes:
        gains: the start controller.  omega0: its omega0 [rad/s].  abscissa: its loop's
            spectral abscissa at the design delay [1/s] (< 0).
        configured_omega0, configured_abscissa: the same for the configured omega0.
        unstable_omega0: the smallest omega0 found unstable (the bisection's upper end; ``inf``
            when the configured start is stable).
        abscissas: how many abscissas the check computed.  note: a sentence when the start was
            moved, else ``""``.
    """

    gains: object
    omega0: float
    abscissa: float
    configured_omega0: float
    configured_abscissa: float
    unstable_omega0: float
    abscissas: int
    note: str


@eqx.filter_jit
def _loop_abscissa(loop, tau, N: int):
    # module level: every omega0 of the search (and a second run) reuses the compiled program
    trace_counts["start_abscissa"] += 1
    lin = linearize(loop, warn=False)
    return spectral_abscissa(lin.A0, lin.A1, tau, N=N)


def safe_start(
    design: DesignProblem, start_at, omega0: float, what: str, abscissa_of=None
) -> SafeStart:
    """A start whose linearised loop is stable at ``design.tau``: ``start_at(omega0)`` if its
    spectral abscissa (Chebyshev degree ``design.N``) is < 0, else ``start_at(w)`` at the largest
    stable ``w`` found by bisection below ``omega0``, with a note saying so (``what`` names the
    start in it). A NaN abscissa (no root converged) counts as unstable. A
    :class:`~jaxdelay.app.config.ConfigError` with advice when no omega0 down to
    ``omega0 / 4096`` is stable. ``abscissa_of(controller) -> float``: how to compute the
    abscissa (default: the linearised loop of ``design`` alone, one compiled program)."""
    tau = float(design.tau)
    count = 0
    if abscissa_of is None:
        abscissa_of = lambda c: _loop_abscissa(design.loop(c), design.tau, design.N)  # noqa: E731

    def abscissa(w: float) -> float:
        nonlocal count
        count += 1
        return float(abscissa_of(start_at(w)))

    s0 = abscissa(omega0)
    if s0 < 0:
        return SafeStart(start_at(omega0), omega0, s0, omega0, s0, math.inf, count, "")
    unstable = (
        f"{what} at omega0 = {omega0:g} rad/s is unstable at tau = {tau:g} s (spectral "
        f"abscissa {s0:+.3g} 1/s at N = {design.N})"
    )
    hi, lo = omega0, None
    for _ in range(SEARCH_TRIES):
        w = hi / SEARCH_FACTOR
        s = abscissa(w)
        if s < 0:
            lo, s_lo = w, s
            break
        hi = w
    if lo is None:
        raise ConfigError(
            f"config key 'problem.omega0': {unstable}, and so is every omega0 tried down to "
            f"{hi:.3g} rad/s: the loop cannot be stabilised by lowering the gains; check "
            "problem.tau, the [robot] and its motors"
        )
    while hi / lo > BISECTION_RATIO:
        mid = math.sqrt(lo * hi)
        s = abscissa(mid)
        if s < 0:
            lo, s_lo = mid, s
        else:
            hi = mid
    note = (
        f"{unstable}; starting from omega0 = {lo:.4g} rad/s instead, the largest stable omega0 "
        f"found by bisection (abscissa {s_lo:+.3g} 1/s; {hi:.4g} rad/s is unstable). Set "
        "problem.omega0 to choose the start."
    )
    return SafeStart(start_at(lo), lo, s_lo, omega0, s0, hi, count, note)


def learn_stage(
    run: RunDir, problem: Problem, design: DesignProblem, formula: DelayedPD, evaluation=None
) -> dict:
    """The optimisation stage: learned gains, loss history, wall time, why it stopped and the
    start (:func:`safe_start`: moved to a stable omega0 if the configured one is unstable)
    (resumable).

    ``evaluation``: ``(design, dt)`` of an :func:`evaluate` the command runs later on the
    training reference at the same delay and Chebyshev degree: the start's abscissa is read
    from that compiled program (which the command compiles anyway) instead of compiling one of
    its own; each check then costs one evaluation run."""
    o, omega0 = problem.config.optimize, problem.config.problem.omega0
    abscissa_of = None
    if evaluation is not None:
        ev_design, ev_dt = evaluation
        if float(ev_design.tau) != float(design.tau) or ev_design.N != design.N:
            raise ValueError("learn_stage: the evaluation is at another delay or degree")

        def abscissa_of(c):
            metrics = _metrics_of_sets(ev_design, stack({FORMULA: c, LEARNED: c}), ev_dt)
            return metrics["abscissa"][0]

    def start_at(w):  # eq. (19)'s Kp scales as omega0^2
        scale = (w / omega0) ** 2
        return problem.start_gains(eqx.tree_at(lambda c: c.Kp, formula, formula.Kp * scale))

    def compute():
        checkpoint = run.path / "optimizer.ckpt"
        if checkpoint.exists():  # a damaged one is refused before the start is checked
            verify_checkpoint(checkpoint)
        what = f"the optimiser's start (eq. (19)'s Kp, Kv = {o.td_init:g} s x Kp)"
        start = safe_start(design, start_at, omega0, what, abscissa_of)
        if start.note:
            log(f"note: {start.note}")
        log(f"optimising Kp, Kv at tau = {float(design.tau)} s (adam, {o.steps} steps max)")
        res = learn(
            design,
            start.gains,
            parametrization_from_name(o.parametrization),
            learning_rate=o.learning_rate,
            b1=o.b1,
            max_steps=o.steps,
            patience=o.patience,
            rtol=o.rtol,
            clip_norm=o.clip_norm,
            checkpoint=checkpoint,
            checkpoint_every=o.checkpoint_every,
            progress=True,
        )
        return {
            "Kp": res.params.Kp,
            "Kv": res.params.Kv,
            "losses": res.losses,
            "best_loss": res.best_loss,
            "steps": res.steps,
            "stopped": res.stopped,
            "seconds": res.seconds,  # summed over the sessions of a resumed run
            "finite": res.finite,  # false: no loss was finite, the "learned" gains are the start
            "reason": res.reason,
            "rejected": res.skipped,  # steps rejected for a non-finite loss (retried, halved)
            "start_omega0": start.omega0,
            "start_abscissa": start.abscissa,
            "configured_abscissa": start.configured_abscissa,
            "start_note": start.note,
        }

    return run.stage("optimize", compute)


def gains_of(stage) -> DelayedPD:
    return DelayedPD(jnp.asarray(stage["Kp"]), jnp.asarray(stage["Kv"]))


def stack(gain_sets: dict[str, DelayedPD]) -> DelayedPD:
    """One controller whose leaves have a leading axis over the gain sets (for vmap)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *gain_sets.values())


def by_name(batched: dict, names) -> dict[str, dict]:
    """Arrays batched over gain sets (leading axis) -> ``{name: {key: array}}``."""
    return {s: {k: np.asarray(v[i]) for k, v in batched.items()} for i, s in enumerate(names)}


def flatten_by_name(by_set: dict[str, dict], prefix: str = "") -> dict:
    """``{name: {key: array}}`` -> ``{"prefix/name/key": array}`` (for arrays.npz)."""
    return {f"{prefix}{s}/{k}": v for s, m in by_set.items() for k, v in m.items()}


def unflatten_by_name(flat: dict, names, prefix: str = "") -> dict[str, dict]:
    """Inverse of :func:`flatten_by_name` (a stage file holds the flat form)."""
    out = {s: {} for s in names}
    for key, v in flat.items():
        s, _, k = key.removeprefix(prefix).rpartition("/")
        out[s][k] = v
    return out


#: how often each jitted function of this module was traced (a repeated call must not retrace)
trace_counts: collections.Counter = collections.Counter()


@eqx.filter_jit
def _metrics_of_sets(design: DesignProblem, controllers: DelayedPD, dt: float) -> dict:
    # module level: a second call with the same shapes reuses the compiled function
    trace_counts["evaluate"] += 1
    return jax.vmap(lambda c: design.metrics(c, dt, trajectory=True).to_dict())(controllers)


def evaluate(design: DesignProblem, gain_sets: dict[str, DelayedPD], dt: float) -> dict:
    """Every metric of each gain set (vmapped), with the joint trajectories, flat by name."""
    return flatten_by_name(by_name(_metrics_of_sets(design, stack(gain_sets), dt), gain_sets))


def json_gains(c: DelayedPD) -> dict:
    return {"Kp": np.asarray(c.Kp, float).tolist(), "Kv": np.asarray(c.Kv, float).tolist()}


def optimizer_summary(learned: dict) -> dict:
    """metrics.json's ``optimizer``: steps, why it stopped, losses, whether any was finite, the
    steps rejected for a non-finite loss and the start (its omega0, abscissa, and the note when
    it was moved to a stable omega0). A stage of an older jaxdelay lacks the last ones."""
    get = lambda k, default: learned[k] if k in learned else default  # noqa: E731
    best = float(learned["best_loss"])
    return {
        "steps": int(learned["steps"]),
        "stopped": str(learned["stopped"]),
        "reason": str(get("reason", "")),
        "seconds": float(learned["seconds"]),
        "initial_loss": float(learned["losses"][0]),
        "best_loss": best,
        "finite": bool(get("finite", np.isfinite(best))),
        "rejected_steps": int(get("rejected", 0)),
        "start": {
            "omega0": float(get("start_omega0", np.nan)),
            "abscissa": float(get("start_abscissa", np.nan)),
            "configured_abscissa": float(get("configured_abscissa", np.nan)),
            "note": str(get("start_note", "")),
        },
    }


def training_finding(opt: dict, reference: str) -> str:
    """The optimisation in sentences: the start when it was moved, then the training; a run
    without a finite loss says that it has no design."""
    note = opt.get("start", {}).get("note", "")
    moved = f"{note[:1].upper()}{note[1:]} " if note else ""
    if not opt.get("finite", True):
        return moved + (
            f"Training on '{reference}' found no finite loss in {opt['steps']} adam steps: "
            f"{opt.get('reason') or opt['stopped']}. The gains labelled '{LEARNED}' are the start "
            "gains, unchanged: this run has no design (exit code 3)."
        )
    why = f": {opt['reason']}" if opt["stopped"] == "non_finite" and opt.get("reason") else ""
    rejected = opt.get("rejected_steps", 0)
    retried = (
        f"; {rejected} step{'s' if rejected > 1 else ''} with a non-finite loss "
        f"{'were' if rejected > 1 else 'was'} rejected and retried at half the length"
        if rejected
        else ""
    )
    return moved + (
        f"Training on '{reference}': loss {opt['initial_loss']:.4g} -> {opt['best_loss']:.4g} "
        f"in {opt['steps']} adam steps ({opt['stopped']}{why}, {opt['seconds']:.1f} s"
        f"{retried})."
    )


def step_check(config: Config, design: DesignProblem, metrics: dict | None, reference: str) -> str:
    """A sentence comparing the training loss (step ``dt``) with the evaluation (``eval_dt``)."""
    o, p = config.objective, config.problem
    only_tracking = all(getattr(o, t) == 0 for t in TERMS if t != "tracking")
    if metrics is None or not only_tracking or HORIZON.get(reference) != design.t1:
        return ""
    ev = float(np.mean(metrics["tracking"])) * o.tracking
    return (
        f" Re-evaluated at dt = {p.eval_dt} s instead of {p.dt} s, the learned gains' loss "
        f"is {ev:.4g}."
    )


def per_joint_table(caption, metrics_by_set: dict, joint_names) -> Table:
    cols = ["metric", "gains", *joint_names, "mean"]
    rows = []
    for m in PER_JOINT:
        for s, values in metrics_by_set.items():
            v = np.asarray(values[m], float)
            rows.append([m, s, *[float(x) for x in v], float(v.mean())])
    return Table(caption, cols, rows)


def loop_table(by_set: dict, robot: Robot | None = None) -> Table:
    """Each gain set's loop-wide metrics; with ``robot``, the caption says what was linearised
    and where (the robot, the delayed PD of each row, its equilibrium near q0)."""
    q0 = "" if robot is None else ", ".join(f"{x:.4g}" for x in np.asarray(robot.q0, float))
    where = (
        ""
        if robot is None
        else f" of {robot.name} under each row's gains, at the loop's equilibrium near "
        f"q0 = [{q0}] (the reference at t = 0)"
    )
    return Table(
        f"Loop-wide stability of the linearised loop{where} (spectral abscissa [1/s], Theorem 1)",
        ["gains", *LOOP_WIDE],
        [[s, *[float(m[k]) for k in LOOP_WIDE]] for s, m in by_set.items()],
    )


def learned_from(path: str, n: int) -> DelayedPD:
    """The learned gains of a finished ``optimize`` or ``compare`` run directory (of n joints)."""
    f = Path(path) / "stages" / "optimize.npz"
    if not f.is_file():
        raise ConfigError(
            f"sweep.learned: {path!r} is not a finished `jaxdelay optimize` run directory (no {f})"
        )
    try:  # an older jaxdelay's file has no SHA-256: its zip CRCs are all that can be checked
        gains = gains_of(read_npz(f, require_checksum=False))
    except DamagedFileError as e:
        raise DamagedFileError(
            f"sweep.learned: stage file {e}; rerun that optimize run (with --restart)"
        ) from None
    if gains.Kp.shape != (n,):
        raise ConfigError(
            f"sweep.learned: the gains in {str(f)!r} are for {gains.Kp.shape[0]} joints; this "
            f"robot has {n} (a run of another robot?)"
        )
    return gains


def chunked_sweep(run: RunDir, design, controller, taus, chunk: int, name: str) -> dict:
    """:func:`jaxdelay.sweep.delay_sweep` in chunks of ``chunk`` delays, each a stage."""
    parts = []
    n_chunks = -(-len(taus) // chunk)
    for c in range(n_chunks):
        sl = taus[c * chunk : (c + 1) * chunk]

        def compute(sl=sl, c=c):
            t = time.perf_counter()
            r = delay_sweep(design, controller, sl)
            out = {"tau": r.tau, **r.metrics.to_dict()}
            log(
                f"  sweep {name}: chunk {c + 1}/{n_chunks} ({len(sl)} delays, "
                f"{time.perf_counter() - t:.1f} s)"
            )
            return out

        parts.append(run.stage(f"sweep_{name}_{c:03d}", compute))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def slug(s: str) -> str:
    """``"eq. (19)"`` -> ``"eq_19"``: a file-name-safe label."""
    return "_".join("".join(ch if ch.isalnum() else " " for ch in s).split())


def sweep_summary(taus, sw: dict, tau_c: float) -> dict:
    """Summary of one gain set's sweep. The tracking range is taken over the delays whose
    simulation finished only (a failed one has no meaningful error); the failed ones are counted
    and listed. Stability figures (linearised loop, no simulation) skip non-finite values."""
    stable = np.asarray(sw["stable"], bool)
    failed = np.asarray(sw["failed"], bool)
    first_unstable = taus[~stable][0] if (~stable).any() else np.inf
    tracking = np.asarray(sw["tracking"], float).mean(axis=1)[~failed]
    finite_max = lambda x: float(np.max(x[np.isfinite(x)])) if np.isfinite(x).any() else np.nan  # noqa: E731
    return {
        "critical_delay": tau_c,
        "first_unstable_grid_delay": float(first_unstable),
        "tracking_mean_min": float(np.min(tracking)) if tracking.size else np.nan,
        "tracking_mean_max": float(np.max(tracking)) if tracking.size else np.nan,
        "abscissa_max": finite_max(np.asarray(sw["abscissa"], float)),
        "theorem1_horizon_max": finite_max(np.asarray(sw["theorem1_horizon"], float)),
        "failed_simulations": int(np.sum(failed)),
        "failed_delays": np.asarray(taus)[failed].tolist(),
    }


def sweep_finding(name: str, m: dict, num: int, grid: tuple[float, float] | None = None) -> str:
    """One gain set's sweep in a sentence; ``grid``: the swept delays' range [s]."""
    ok = num - m["failed_simulations"]
    if ok:
        ise = (
            f"mean ISE {m['tracking_mean_min']:.4g} to {m['tracking_mean_max']:.4g} over the "
            f"{ok} of {num} delays whose simulation finished"
        )
    else:
        ise = f"no simulation of the {num} delays finished (no tracking error)"
    failed = (
        f"; {m['failed_simulations']} failed simulations (tau = "
        f"{np.round(m['failed_delays'], 4).tolist()} s; rerun with a smaller dt)"
        if m["failed_simulations"]
        else "; no failed simulation"
    )
    tc, first = m["critical_delay"], m["first_unstable_grid_delay"]
    on = "" if grid is None else f" [{grid[0]:.4g}, {grid[1]:.4g}] s"
    unstable = (
        f"first unstable grid delay {first:.4g} s"
        if np.isfinite(first)
        else f"no unstable delay on the grid{on}"
    )
    critical = (
        f"critical delay {tc:.4g} s"
        if np.isfinite(tc)
        else "stable at every delay (no critical delay)"
        if tc == np.inf
        else "no critical delay found"
    )
    return (
        f"{name}: {critical} ({unstable}); {ise}; Theorem 1 horizon at most "
        f"{m['theorem1_horizon_max']:.3g} s{failed}."
    )


def robot_gains_table(title: str, gains, robot):
    """The gains table of a command's report (:func:`gains_table`) for the robot at hand: its
    joint names, types and back-EMF gains N_v C_E."""
    return gains_table(
        title,
        gains,
        robot.joint_names,
        robot.plant.motors.back_emf_gain(),
        robot.plant.chain.joint_types,
    )
