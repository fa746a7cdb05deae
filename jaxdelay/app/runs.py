"""The runs behind ``jaxdelay optimize | sweep | compare``: one output directory per run.

Each run directory holds

* ``config.toml`` -- the resolved configuration (written first, after it has been checked);
* ``stages/*.npz`` -- every finished piece of work (a sweep chunk, an evaluation, the learned
  gains), written atomically; a rerun with the same configuration and directory loads them
  instead of recomputing, and the optimiser resumes from ``optimizer.ckpt``;
* ``metrics.json``, ``arrays.npz``, ``figures/*.png`` and ``report.md`` -- the results.

A directory that holds a run with a *different* configuration is refused (nothing is written;
the message names the differing keys), and so is a directory another live run holds (lock file
``.lock``).
"""

from __future__ import annotations

import atexit
import contextlib
import contextvars
import functools
import os
import socket
import sys
import threading
import time
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.app import plotting
from jaxdelay.app.config import ConfigError, dumps
from jaxdelay.app.report import Report
from jaxdelay.design import LOSS_TERMS, PDDesign, formula_gains, learn_pd_gains, pd_design
from jaxdelay.design.sweep import critical_delays, delay_sweep, gain_map, reoptimize_per_delay
from jaxdelay.document import Section, Table
from jaxdelay.io import check_output_dir, write_json_atomic, write_npz_atomic, write_text_atomic
from jaxdelay.paper.fts_table import design_loops, fts_comparison
from jaxdelay.paper.printed import PAPER_Q0
from jaxdelay.paper.references import AMPLITUDE, HORIZON, paper_reference
from jaxdelay.paper.robot import paper_plant

__all__ = ["RunDir", "run_compare", "run_optimize", "run_sweep"]

PER_JOINT = ("tracking", "effort", "voltage")
LOOP_WIDE = ("abscissa", "theorem1_lambda_max", "theorem1_margin", "theorem1_horizon")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class RunDir:
    """An output directory bound to one resolved configuration (see the module docstring).

    The directory is claimed for the life of the run by a lock file ``.lock`` (created
    atomically, holding the pid and host): a second run on the same directory is refused while
    the first is alive; a lock left by a process that no longer exists (killed) is taken over.
    The lock is released by :meth:`finish` or at interpreter exit.
    """

    def __init__(self, path, command: str, config: dict):
        self.path = check_output_dir(path)
        text = f"# jaxdelay {command}\n" + dumps(config)
        cfg = self.path / "config.toml"
        if not cfg.exists() and self.path.is_dir():
            # config.toml itself may appear meanwhile (a racing run that just claimed it)
            foreign = [
                f.name for f in self.path.iterdir() if not _ours(f.name) and f.name != cfg.name
            ]
            if foreign:
                raise RunDirError(
                    f"output directory {str(self.path)!r} exists and is not a jaxdelay run "
                    f"directory (no config.toml; holds {sorted(foreign)[:3]}); choose a new --out"
                )
        self._lock = _claim(self.path)
        if _OPENED.get() is not None:
            _OPENED.get().append(self)
        try:  # checked again under the lock: another run may have written it meanwhile
            if cfg.exists():
                old = cfg.read_text(encoding="utf-8", errors="replace")
                if old != text:
                    raise RunDirError(
                        f"output directory {str(self.path)!r} holds a run with another "
                        f"command or configuration ({_config_diff(old, text)}); choose a new "
                        "--out "
                        "(or delete the directory)"
                    )
                self.resumed = True
            else:
                write_text_atomic(cfg, text)
                self.resumed = False
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Give up the claim on the directory (idempotent)."""
        if self._lock is not None:
            _release(self._lock)
            self._lock = None

    def stage(self, name: str, compute) -> dict:
        """Arrays of the stage ``name``: loaded if done before, else computed and saved."""
        f = self.path / "stages" / f"{name}.npz"
        if f.exists():
            with np.load(f) as data:
                return {k: data[k] for k in data.files}
        out = {k: np.asarray(v) for k, v in compute().items()}
        write_npz_atomic(f, out)
        return out

    def finish(self, metrics: dict, arrays: dict, report: Report) -> None:
        write_json_atomic(self.path / "metrics.json", metrics)
        write_npz_atomic(self.path / "arrays.npz", arrays)
        write_text_atomic(self.path / "report.md", report.to_markdown())
        self.release()


class RunDirError(ConfigError):
    """An output directory that cannot take this run (named in the message)."""


LOCK = ".lock"
_OPENED: contextvars.ContextVar[list | None] = contextvars.ContextVar("run_dirs", default=None)


def _releasing(run):
    """``run_*`` releases the directories it claimed when it returns or raises (so that a
    failed run in a long-lived process, a notebook say, does not keep its directory locked)."""

    @functools.wraps(run)
    def wrapper(*args, **kwargs):
        token = _OPENED.set([])
        try:
            return run(*args, **kwargs)
        finally:
            for d in _OPENED.get():
                d.release()
            _OPENED.reset(token)

    return wrapper


_HELD: set[Path] = set()  # lock files of this process, released at exit (and on Ctrl-C)


def _ours(name: str) -> bool:
    """Files another run may have in a directory it is just claiming: its lock, the write probe
    of :func:`check_output_dir` and the temporary file of an atomic write."""
    return (
        name == LOCK
        or name.startswith(".jaxdelay-probe.")
        or (name.startswith(".") and name.endswith(".tmp"))
    )


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _claim(path: Path) -> Path:
    """Create ``path/.lock`` atomically or refuse with the holder's pid."""
    path.mkdir(parents=True, exist_ok=True)
    lock = path / LOCK
    me = f"{os.getpid()} {socket.gethostname()}\n"
    # the lock is written beside and hard-linked into place: link() fails if the name exists
    # (as O_EXCL does), and a reader never sees a lock file without its pid
    tmp = path / f".lock.{os.getpid()}.{threading.get_ident()}.tmp"
    tmp.write_text(me)
    try:
        return _link_lock(path, lock, tmp)
    finally:
        tmp.unlink()


def _link_lock(path: Path, lock: Path, tmp: Path) -> Path:
    for _ in range(5):
        try:
            os.link(tmp, lock)
        except FileExistsError:
            try:
                pid_text, _, host = lock.read_text().strip().partition(" ")
                pid = int(pid_text)
            except (OSError, ValueError):  # gone meanwhile (released or taken over): again
                time.sleep(0.05)
                continue
            if host == socket.gethostname() and not _pid_alive(pid):
                # stale: its process is gone (killed). Rename first, so that of two runs
                # taking it over only one succeeds; the loser sees the winner's new lock.
                with contextlib.suppress(FileNotFoundError):
                    os.rename(lock, tmp.with_suffix(".stale.tmp"))
                    os.unlink(tmp.with_suffix(".stale.tmp"))
                    _log(f"note: took over the stale lock of process {pid} (no longer running)")
                continue
            raise RunDirError(
                f"output directory {str(path)!r} is in use by another jaxdelay run (pid {pid} "
                f"on {host}; lock file {str(lock)!r}); wait for it to finish or choose another "
                "--out"
            ) from None
        _HELD.add(lock)
        return lock
    raise RunDirError(f"could not claim output directory {str(path)!r} (lock file {str(lock)!r})")


def _release(lock: Path) -> None:
    _HELD.discard(lock)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(lock)


@atexit.register
def release_locks() -> None:
    """Release every run directory this process holds (at exit, and by the CLI on Ctrl-C)."""
    for lock in list(_HELD):
        _release(lock)


def _config_diff(old: str, new: str) -> str:
    """The keys in which two stored configurations differ, e.g. ``optimize.steps: 60 -> 80``."""
    head = lambda t: t.split("\n", 1)[0].removeprefix("# jaxdelay ").strip()  # noqa: E731
    if head(old) != head(new):
        return f"command {head(old)!r}, not {head(new)!r}"
    try:
        a, b = tomllib.loads(old), tomllib.loads(new)
    except tomllib.TOMLDecodeError as e:
        return f"its config.toml is not valid TOML: {e}"
    keys = sorted({(s, k) for c in (a, b) for s, t in c.items() for k in t})
    get = lambda c, s, k: c.get(s, {}).get(k, "(absent)")  # noqa: E731
    diff = [
        f"{s}.{k}: {get(a, s, k)!r} there, {get(b, s, k)!r} now"
        for s, k in keys
        if get(a, s, k) != get(b, s, k)
    ]
    return "; ".join(diff[:4]) + (f"; {len(diff) - 4} more" if len(diff) > 4 else "")


# ---------------------------------------------------------------------------------------------
# the problem of a configuration


def _plant_and_q0(config):
    if config["problem"]["preset"] != "paper":  # the schema allows only "paper"
        raise ConfigError(f"problem.preset: unknown preset {config['problem']['preset']!r}")
    return paper_plant(), jnp.asarray(PAPER_Q0)


def _design(config, plant, q0, reference: str, t1=None, dt=None, max_delay=None) -> PDDesign:
    p, o = config["problem"], config["objective"]
    return pd_design(
        plant,
        paper_reference(reference, plant, q0),
        p["tau"],
        p["t1"] if t1 is None else t1,
        p["dt"] if dt is None else dt,
        AMPLITUDE,
        weights={t: o[t] for t in LOSS_TERMS},
        u_scale=o["u_scale"],
        u_max=o["u_max"],
        alpha=o["alpha"],
        beta=o["beta"],
        t_final=o["t_final"],
        abscissa_target=o["abscissa_target"],
        N=o["N"],
        max_delay=max_delay,
        fts_target=o["fts_target"],
    )


def _learn(run: RunDir, config, design: PDDesign, formula: dict) -> dict:
    """The optimisation stage: learned gains, loss history, wall time (resumable)."""
    o = config["optimize"]
    init = {"Kp": formula["Kp"], "Kv": o["td_init"] * formula["Kp"]}

    def compute():
        _log(f"optimising Kp, Kv at tau = {float(design.tau)} s (adam, {o['steps']} steps max)")
        res = learn_pd_gains(
            design,
            init,
            learning_rate=o["learning_rate"],
            max_steps=o["steps"],
            patience=o["patience"],
            rtol=o["rtol"],
            clip_norm=o["clip_norm"],
            parametrization=o["parametrization"],
            checkpoint=run.path / "optimizer.ckpt",
            checkpoint_every=o["checkpoint_every"],
        )
        return {
            "Kp": res.params["Kp"],
            "Kv": res.params["Kv"],
            "losses": res.losses,
            "best_loss": res.best_loss,
            "steps": res.steps,
            "stopped": res.stopped,
            "seconds": res.seconds,  # summed over the sessions of a resumed run
        }

    return run.stage("optimize", compute)


def _optimizer_summary(learned: dict) -> dict:
    return {
        "steps": int(learned["steps"]),
        "stopped": str(learned["stopped"]),
        "seconds": float(learned["seconds"]),
        "initial_loss": float(learned["losses"][0]),
        "best_loss": float(learned["best_loss"]),
    }


def _training_finding(opt: dict, reference: str) -> str:
    return (
        f"Training on '{reference}': loss {opt['initial_loss']:.4g} -> {opt['best_loss']:.4g} "
        f"in {opt['steps']} adam steps ({opt['stopped']}, {opt['seconds']:.1f} s)."
    )


def _gains(stage) -> dict:
    return {"Kp": jnp.asarray(stage["Kp"]), "Kv": jnp.asarray(stage["Kv"])}


def _stack(gain_sets: list[dict]) -> dict:
    return {k: jnp.stack([g[k] for g in gain_sets]) for k in ("Kp", "Kv")}


def _evaluate(design: PDDesign, gain_sets: list[dict], dt: float) -> dict:
    """Every metric of each gain set (vmapped) and the joint trajectories."""

    @jax.jit
    def run(gs):
        return jax.vmap(lambda g: design.metrics(g, dt, trajectory=True))(gs)

    return run(_stack(gain_sets))


def _json_gains(g) -> dict:
    return {k: np.asarray(v, float).tolist() for k, v in g.items()}


def _per_joint_table(caption, names, metrics_by_set: dict, n: int) -> Table:
    cols = ["metric", "gains", *[f"joint {i + 1}" for i in range(n)], "mean"]
    rows = []
    for m in names:
        for s, values in metrics_by_set.items():
            v = np.asarray(values[m], float)
            rows.append([m, s, *[float(x) for x in v], float(v.mean())])
    return Table(caption, cols, rows)


# ---------------------------------------------------------------------------------------------
# jaxdelay optimize


@_releasing
def run_optimize(config: dict, out) -> dict:
    """Learn Kp, Kv at ``problem.tau`` on ``problem.reference``; compare with eq. (19)."""
    plant, q0 = _plant_and_q0(config)
    p = config["problem"]
    design = _design(config, plant, q0, p["reference"])
    run = RunDir(out, "optimize", config)
    formula = formula_gains(plant, q0, p["omega0"])
    learned = _learn(run, config, design, formula)
    ev = run.stage(
        "evaluate",
        lambda: _evaluate(design, [formula, _gains(learned)], p["eval_dt"]),
    )
    sets = {"eq. (19)": formula, "learned": _gains(learned)}
    by_set = {s: {k: ev[k][i] for k in ev} for i, s in enumerate(sets)}
    unit = np.asarray(plant.motors.back_emf_gain())
    metrics = {
        "tau": p["tau"],
        "reference": p["reference"],
        "gains": {s: _json_gains(g) for s, g in sets.items()},
        "gains_over_NvCE": {
            s: {k: (np.asarray(g[k]) / unit).tolist() for k in g} for s, g in sets.items()
        },
        "optimizer": _optimizer_summary(learned),
        "metrics": {
            s: {k: np.asarray(v).tolist() for k, v in m.items() if k not in ("q", "q_ref", "ts")}
            for s, m in by_set.items()
        },
    }
    figs = [
        plotting.curves(
            np.arange(1, len(learned["losses"]) + 1),
            {"loss": learned["losses"]},
            "adam step",
            "loss",
            f"Training loss at tau = {p['tau']} s ({p['reference']})",
            run.path / "figures" / "loss.png",
            logy=True,
        ),
        plotting.joint_panels(
            ev["ts"][0],
            {s: ev["q"][i] for i, s in enumerate(sets)},
            plant.chain.joint_types,
            f"{p['reference']} response at tau = {p['tau']} s",
            run.path / "figures" / "response.png",
            reference=ev["q_ref"][0],
        ),
    ]
    sec = Section("optimize", f"Learned vs eq. (19) gains at tau = {p['tau']} s")
    sec.findings.append(
        _training_finding(metrics["optimizer"], p["reference"])
        + _step_check(config, design, by_set, p["reference"])
    )
    sec.tables.append(
        Table(
            "Gains in units of N_v C_E (Kp: rad/s, Kv: 1)",
            ["gains", "gain", *[f"joint {i + 1}" for i in range(plant.n)]],
            [
                [s, k, *[float(x) for x in v]]
                for s, g in metrics["gains_over_NvCE"].items()
                for k, v in g.items()
            ],
        )
    )
    sec.tables.append(
        _per_joint_table(
            f"Per-joint metrics (evaluation step {p['eval_dt']} s)", PER_JOINT, by_set, plant.n
        )
    )
    sec.tables.append(_loop_table(by_set))
    sec.figures += [str(f.relative_to(run.path)) for f in figs]
    report = Report("jaxdelay optimize", summary=False)
    report.add(sec)
    run.finish(
        metrics,
        {
            "losses": learned["losses"],
            **{f"{s}/{k}": v for s, m in by_set.items() for k, v in m.items()},
        },
        report,
    )
    return metrics


def _step_check(config, design: PDDesign, by_set, reference: str) -> str:
    """A sentence comparing the training loss (step ``dt``) with the evaluation (``eval_dt``)."""
    o, p = config["objective"], config["problem"]
    only_tracking = all(o[t] == 0 for t in LOSS_TERMS if t != "tracking")
    if by_set is None or not only_tracking or HORIZON.get(reference) != design.t1:
        return ""
    ev = float(np.mean(by_set["learned"]["tracking"])) * o["tracking"]
    return (
        f" Re-evaluated at dt = {p['eval_dt']} s instead of {p['dt']} s, the learned gains' loss "
        f"is {ev:.4g}."
    )


def _loop_table(by_set: dict) -> Table:
    return Table(
        "Loop-wide stability of the linearised loop (spectral abscissa [1/s], Theorem 1)",
        ["gains", *LOOP_WIDE],
        [[s, *[float(m[k]) for k in LOOP_WIDE]] for s, m in by_set.items()],
    )


# ---------------------------------------------------------------------------------------------
# jaxdelay sweep


def _learned_from(path: str) -> dict:
    f = Path(path) / "stages" / "optimize.npz"
    if not f.is_file():
        raise ConfigError(
            f"sweep.learned: {path!r} is not a finished `jaxdelay optimize` run directory (no {f})"
        )
    with np.load(f) as d:
        return {"Kp": jnp.asarray(d["Kp"]), "Kv": jnp.asarray(d["Kv"])}


def _chunked_sweep(run: RunDir, design, gains, taus, chunk: int, name: str, dt=None) -> dict:
    parts = []
    n_chunks = -(-len(taus) // chunk)
    for c in range(n_chunks):
        sl = taus[c * chunk : (c + 1) * chunk]

        def compute(sl=sl, c=c):
            t = time.perf_counter()
            out = delay_sweep(design, gains, sl, dt=dt)
            _log(
                f"  sweep {name}: chunk {c + 1}/{n_chunks} ({len(sl)} delays, "
                f"{time.perf_counter() - t:.1f} s)"
            )
            return out

        parts.append(run.stage(f"sweep_{name}_{c:03d}", compute))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _slug(s: str) -> str:
    """``"eq. (19)"`` -> ``"eq_19"``: a file-name-safe label."""
    return "_".join("".join(ch if ch.isalnum() else " " for ch in s).split())


def _sweep_summary(taus, sw: dict, tau_c: float) -> dict:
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


def _sweep_finding(name: str, m: dict, num: int) -> str:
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
    return (
        f"{name}: critical delay {m['critical_delay']:.4g} s (first unstable grid delay "
        f"{m['first_unstable_grid_delay']:.4g} s); {ise}; Theorem 1 horizon at most "
        f"{m['theorem1_horizon_max']:.3g} s{failed}."
    )


@_releasing
def run_sweep(config: dict, out) -> dict:
    """Delay sweep of the eq. (19) (and learned) gains, critical delays, (Kp, Kv) map and
    per-delay re-optimisation."""
    plant, q0 = _plant_and_q0(config)
    p, s = config["problem"], config["sweep"]
    sets = {"eq. (19)": formula_gains(plant, q0, p["omega0"])}
    if s["learned"]:
        sets["learned"] = _learned_from(s["learned"])
    taus = np.linspace(s["tau_min"], s["tau_max"], s["num"])
    design = _design(
        config,
        plant,
        q0,
        p["reference"],
        t1=s["t1"],
        dt=s["dt"],
        max_delay=max(float(taus.max()), p["tau"]),
    )
    run = RunDir(out, "sweep", config)
    _log(
        f"sweeping {len(taus)} delays in [{s['tau_min']}, {s['tau_max']}] s on "
        f"{len(jax.devices())} device(s)"
    )
    sweeps = {
        n: _chunked_sweep(run, design, g, taus, s["chunk"], _slug(n)) for n, g in sets.items()
    }
    tc = run.stage(
        "critical_delays", lambda: {"tau_c": critical_delays(design, _stack(list(sets.values())))}
    )["tau_c"]
    gmap = run.stage(
        "gain_map",
        lambda: (lambda c: {"abscissa": c.abscissa})(
            gain_map(design, s["map_kp"], s["map_kv"], p["tau"])
        ),
    )
    metrics = {
        "devices": len(jax.devices()),
        "taus": [float(taus[0]), float(taus[-1]), len(taus)],
        "gain_sets": {
            n: {**_json_gains(g), **_sweep_summary(taus, sweeps[n], float(tc[i]))}
            for i, (n, g) in enumerate(sets.items())
        },
        "gain_map": {
            "tau": p["tau"],
            "kp": s["map_kp"],
            "kv": s["map_kv"],
            "stable_points": int(np.sum(gmap["abscissa"] < 0)),
            "points": int(gmap["abscissa"].size),
        },
    }
    arrays = {
        "tau": taus,
        **{f"{n}/{k}": v for n, sw in sweeps.items() for k, v in sw.items()},
        "gain_map/abscissa": gmap["abscissa"],
    }
    fig_dir = run.path / "figures"
    vl = {f"tau_c {n}": float(tc[i]) for i, n in enumerate(sets)}
    curves = [  # (series of a sweep, y label, title, file, log y, critical-delay markers)
        (lambda sw: sw["tracking"].mean(axis=1), "mean normalised ISE",
         "Tracking error against the delay", "tracking_vs_tau", True, vl),
        (lambda sw: sw["abscissa"], "spectral abscissa [1/s]",
         "Exact stability against the delay", "abscissa_vs_tau", False, vl),
        (lambda sw: sw["theorem1_horizon"], "Theorem 1 horizon [s]",
         "Theorem 1 (eq. 23) horizon", "theorem1_horizon_vs_tau", True, None),
    ]  # fmt: skip
    figs = [
        plotting.curves(
            taus,
            {n: series(sw) for n, sw in sweeps.items()},
            "tau [s]",
            ylabel,
            title,
            fig_dir / f"{name}.png",
            logy=logy,
            vlines=marks,
        )
        for series, ylabel, title, name, logy, marks in curves
    ] + [
        plotting.gain_chart_plot(
            s["map_kp"],
            s["map_kv"],
            gmap["abscissa"],
            f"Spectral abscissa over (Kp, Kv) at tau = {p['tau']} s",
            fig_dir / "gain_map.png",
            xlabel="Kp / (N_v C_E) [rad/s]",
            ylabel="Kv / (N_v C_E)",
        ),
    ]
    sec = Section("sweep", f"Delay sweep over {len(taus)} delays")
    for n, m in metrics["gain_sets"].items():
        sec.findings.append(_sweep_finding(n, m, len(taus)))
    g = metrics["gain_map"]
    sec.findings.append(
        f"(Kp, Kv) map at tau = {g['tau']} s: {g['stable_points']} of "
        f"{g['points']} grid points stable."
    )
    if s["reoptimize"]:
        rt = np.linspace(max(s["tau_min"], 1e-3), s["tau_max"], s["reoptimize"])
        # warm start from the learned gains when the sweep has them, else from eq. (19)
        start = "learned" if "learned" in sets else "eq. (19)"
        init = sets[start]
        if start == "eq. (19)":
            init = {"Kp": init["Kp"], "Kv": config["optimize"]["td_init"] * init["Kp"]}

        def reopt():
            t = time.perf_counter()
            _log(f"  re-optimising the gains at {len(rt)} delays in one vmapped optimisation")
            r = reoptimize_per_delay(
                design,
                init,
                rt,
                steps=s["reoptimize_steps"],
                learning_rate=config["optimize"]["learning_rate"],
                clip_norm=config["optimize"]["clip_norm"],
                parametrization=config["optimize"]["parametrization"],
            )
            return {
                "tau": rt,
                "Kp": r.params["Kp"],
                "Kv": r.params["Kv"],
                "best_loss": r.best_loss,
                "losses": r.losses,
                "seconds": time.perf_counter() - t,
            }

        ro = run.stage("reoptimize", reopt)
        unit = np.asarray(plant.motors.back_emf_gain())
        arrays.update({f"reoptimize/{k}": v for k, v in ro.items()})
        metrics["reoptimize"] = {
            "tau": rt.tolist(),
            "Kp_over_NvCE": (ro["Kp"] / unit).tolist(),
            "best_loss": ro["best_loss"].tolist(),
            "seconds": float(ro["seconds"]),
        }
        figs.append(
            plotting.curves(
                rt,
                {f"joint {i + 1}": ro["Kp"][:, i] / unit[i] for i in range(plant.n)},
                "tau [s]",
                "learned Kp / (N_v C_E) [rad/s]",
                "Gains re-optimised at each delay",
                fig_dir / "reoptimized_kp.png",
                logy=True,
            )
        )
        ok = np.isfinite(ro["best_loss"])
        metrics["reoptimize"]["failed_delays"] = rt[~ok].tolist()
        sec.findings.append(
            f"re-optimised from the {start} gains at {len(rt)} delays "
            f"({s['reoptimize_steps']} adam steps each, "
            f"{float(ro['seconds']):.1f} s in one call): Kp/(N_v C_E) of joint 1 from "
            f"{ro['Kp'][0, 0] / unit[0]:.3g} at tau = {rt[0]:.3g} s to "
            f"{ro['Kp'][-1, 0] / unit[0]:.3g} at {rt[-1]:.3g} s."
            + (
                f" The loss was never finite at tau = {rt[~ok].round(4).tolist()} s (simulation "
                "unstable at this step; rerun with a smaller sweep.dt): gains left at the start."
                if (~ok).any()
                else ""
            )
        )
    sec.figures += [str(f.relative_to(run.path)) for f in figs]
    report = Report("jaxdelay sweep", summary=False)
    report.add(sec)
    run.finish(metrics, arrays, report)
    return metrics


# ---------------------------------------------------------------------------------------------
# jaxdelay compare


@_releasing
def run_compare(config: dict, out) -> dict:
    """Learned (at ``problem.tau`` on ``problem.reference``) vs eq. (19) gains on every metric,
    on every reference of ``compare.references``, and over a delay sweep."""
    plant, q0 = _plant_and_q0(config)
    p, c = config["problem"], config["compare"]
    train = _design(config, plant, q0, p["reference"], max_delay=max(p["tau"], c["sweep_tau_max"]))
    run = RunDir(out, "compare", config)
    formula = formula_gains(plant, q0, p["omega0"])
    learned = _learn(run, config, train, formula)
    sets = {"eq. (19)": formula, "learned": _gains(learned)}
    evals = {}
    for ref in c["references"]:
        design = _design(config, plant, q0, ref, t1=HORIZON[ref], dt=p["eval_dt"])

        def compute(design=design, ref=ref):
            t = time.perf_counter()
            out = _evaluate(design, list(sets.values()), p["eval_dt"])
            _log(
                f"  evaluated {ref} ({HORIZON[ref]} s at dt = {p['eval_dt']} s, "
                f"{time.perf_counter() - t:.1f} s)"
            )
            return out

        evals[ref] = run.stage(f"evaluate_{_slug(ref)}", compute)
    taus = np.linspace(0.0, c["sweep_tau_max"], c["sweep_num"])
    sweeps = {n: _chunked_sweep(run, train, g, taus, len(taus), _slug(n)) for n, g in sets.items()}
    tc = run.stage(
        "critical_delays", lambda: {"tau_c": critical_delays(train, _stack(list(sets.values())))}
    )["tau_c"]

    names = list(sets)
    per_ref = {
        ref: {s: {k: ev[k][i] for k in ev} for i, s in enumerate(names)}
        for ref, ev in evals.items()
    }
    trained = p["reference"]
    metrics = {
        "tau": p["tau"],
        "trained_on": trained,
        "gains": {s: _json_gains(g) for s, g in sets.items()},
        "optimizer": _optimizer_summary(learned),
        "references": {
            ref: {
                s: {k: np.asarray(m[k]).tolist() for k in (*PER_JOINT, *LOOP_WIDE, "failed")}
                for s, m in d.items()
            }
            for ref, d in per_ref.items()
        },
        "critical_delay": {s: float(tc[i]) for i, s in enumerate(names)},
        "delay_sweep": {
            s: _sweep_summary(taus, sweeps[s], float(tc[i])) for i, s in enumerate(names)
        },
    }
    ratio = {
        ref: float(np.mean(d["learned"]["tracking"]) / np.mean(d["eq. (19)"]["tracking"]))
        for ref, d in per_ref.items()
    }
    metrics["tracking_ratio_learned_over_formula"] = ratio

    fig_dir = run.path / "figures"
    figs = [
        plotting.grouped_bars(
            list(per_ref),
            {s: [np.mean(per_ref[r][s]["tracking"]) for r in per_ref] for s in names},
            "mean normalised ISE",
            f"Tracking error per reference at tau = {p['tau']} s (trained on {trained})",
            fig_dir / "tracking_per_reference.png",
        )
    ]
    if trained in per_ref:
        figs.append(
            plotting.grouped_bars(
                [f"joint {i + 1}" for i in range(plant.n)],
                {s: per_ref[trained][s]["tracking"] for s in names},
                "normalised ISE",
                f"Per-joint tracking error on the training reference ({trained})",
                fig_dir / "tracking_per_joint.png",
            )
        )
    for ref, ev in evals.items():
        figs.append(
            plotting.joint_panels(
                ev["ts"][0],
                {s: ev["q"][i] for i, s in enumerate(names)},
                plant.chain.joint_types,
                f"{ref} at tau = {p['tau']} s",
                fig_dir / f"response_{_slug(ref)}.png",
                reference=ev["q_ref"][0],
            )
        )
    figs.append(
        plotting.curves(
            taus,
            {
                f"{s} (tau_c {tc[i]:.3g} s)": sweeps[s]["tracking"].mean(axis=1)
                for i, s in enumerate(names)
            },
            "tau [s]",
            "mean normalised ISE",
            f"Robustness to the delay ({trained})",
            fig_dir / "tracking_vs_tau.png",
            logy=True,
            vlines={f"tau_c {s}": float(tc[i]) for i, s in enumerate(names)},
        )
    )

    sec = Section("compare", f"Learned vs eq. (19) gains at tau = {p['tau']} s")
    sec.findings.append(
        _training_finding(metrics["optimizer"], trained)
        + _step_check(config, train, per_ref.get(trained), trained)
    )
    better = [r for r, v in ratio.items() if v < 1]
    sec.findings.append(
        "Mean tracking error, learned / eq. (19): "
        + ", ".join(f"{r} {v:.3g}" for r, v in ratio.items())
        + f" -- the learned gains track better on {len(better)} of {len(ratio)} references."
    )
    absc = {s: float(per_ref[next(iter(per_ref))][s]["abscissa"]) for s in names}
    sec.findings.append(
        "Stability of the linearised loop: spectral abscissa "
        + ", ".join(f"{s} {absc[s]:.3g} 1/s" for s in names)
        + "; critical delay "
        + ", ".join(f"{s} {metrics['critical_delay'][s]:.4g} s" for s in names)
        + "."
    )
    for ref, d in per_ref.items():
        sec.tables.append(
            _per_joint_table(
                f"{ref} ({'trained' if ref == trained else 'not trained on'}): per-joint metrics",
                PER_JOINT,
                d,
                plant.n,
            )
        )
    sec.tables.append(_loop_table(per_ref[next(iter(per_ref))]))
    fts_tab, fts_fig, fts_notes, metrics["fts"] = fts_comparison(
        design_loops(train, sets), p["tau"], "fts_growth.png"
    )
    sec.tables.append(fts_tab)
    sec.findings += fts_notes
    sec.figures += [str(f.relative_to(run.path)) for f in figs] + [fts_fig]
    report = Report("jaxdelay compare", summary=False)
    report.add(sec)
    arrays = {
        "tau": taus,
        "losses": learned["losses"],
        **{f"sweep/{s}/{k}": v for s, sw in sweeps.items() for k, v in sw.items()},
        **{f"{ref}/{k}": v for ref, ev in evals.items() for k, v in ev.items()},
    }
    run.finish(metrics, arrays, report)
    return metrics
