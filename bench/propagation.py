"""Chains 40 deep: how lag and spacing error propagate along a lead-follower chain, measured in
distributed runs and set beside the linearised follower law. Writes ``docs/propagation.md``.

Every configuration is one ``clusterspace run chain:N`` (one OS process per robot over Zenoh,
a router above 25 robots) on the paper's sine (20 s period), its follower options given on
the command line (``--set``, ``--feedforward``, ``--sensing-delay``). Each robot of the chain
gives its lag behind the root and the amplitude of its spacing error at the sine's
frequency (:mod:`bench.propmeasure`); the per-hop lag is fitted with its interval beside
:func:`cluster.sensing.hop_lag`, and the error amplitude at every depth is set beside the
follower law linearised about its steady state (:mod:`cluster.hopresponse`).

Run alone on the machine (``/work/shared/tools/one-at-a-time``):

    python bench/propagation.py              # the page (about 12 minutes)
    python bench/propagation.py --quick      # chain:6, short runs: a smoke test
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.scenario.catalog import resolve_scenario
from agents.scenario.spec import Scenario
from bench._common import REPO, fmt, machine_info, table
from bench.cli import progress, verdict
from bench.propmeasure import (
    Measured,
    Predicted,
    fit_ratio,
    fit_slope,
    measure,
    predict,
    simulated_amplitudes,
)

OUT = REPO / "docs" / "propagation.md"
#: Targets of issue 25 item 4.
SLOPE_TOL = 0.05
AMP_TOL = 0.10
#: A per-hop amplitude ratio this close to 1 is "neutral" rather than damping or amplifying.
NEUTRAL = 0.01


@dataclass(frozen=True)
class Config:
    """One configuration: its label, chain length, control mode, flags and duration."""

    label: str
    n: int
    control: str
    flags: tuple[str, ...]
    duration: float
    amplifying: bool = False


def configs(quick: bool) -> list[Config]:
    """The runs of the page: with and without feed-forward, periodic and event, 40 hops;
    and one that the law predicts amplifies the error (an integral gain, no feed-forward;
    12 hops and a 0.3 m sine so that the grown error stays in the linear range)."""
    n, amp_n = (6, 6) if quick else (41, 13)
    ff = ("--sensing-delay", "0.3")
    none = ("--feedforward", "none")
    amp = ("--feedforward", "none", "--set", "gains.ki=0.2", "--set", "gains.i_limit=100",
           "--set", "trajectory.amplitude=0.3")
    d_ff, d_none, d_amp = (75.0, 80.0, 80.0) if quick else (120.0, 120.0, 110.0)
    return [
        Config("feed-forward, periodic", n, "periodic", ff, d_ff),
        Config("feed-forward, event", n, "event", ff, d_ff),
        Config("no feed-forward, periodic", n, "periodic", none, d_none),
        Config("no feed-forward, event", n, "event", none, d_none),
        Config("no feed-forward + ki = 0.2, periodic", amp_n, "periodic", amp, d_amp,
               amplifying=True),
    ]


def reference(cfg: Config) -> tuple[str, list[str]]:
    """The ``clusterspace run`` flags of a configuration, and the reference they make."""
    from agents.cli import parser

    argv = ["run", f"chain:{cfg.n}", *cfg.flags, "--set", f"duration={cfg.duration:g}"]
    ns = parser().parse_args(argv)
    return str(ns.scenario), argv


def run(cfg: Config, runs_dir: Path) -> tuple[Path, dict[str, Any], float]:
    """One ``clusterspace run``; its folder, ``report.json`` and wall time."""
    _, argv = reference(cfg)
    cmd = [sys.executable, "-m", "agents.cli", *argv, "--control", cfg.control,
           "--duration", f"{cfg.duration:g}", "--runs-dir", str(runs_dir), "--quiet"]
    log = runs_dir / f"{re.sub(r'[^a-z0-9]+', '-', cfg.label.lower())}.log"
    started = time.monotonic()
    with log.open("w") as out:
        code = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                              timeout=cfg.duration + 240, check=False).returncode
    text = log.read_text(errors="replace")
    m = re.search(r"\[run\] run folder: (\S+)", text)
    if m is None:
        raise RuntimeError(f"{cfg.label}: no run folder (exit {code}); see {log}:\n{text[-2000:]}")
    run_dir = Path(m.group(1))
    run_dir = run_dir if run_dir.is_absolute() else REPO / run_dir
    if not (run_dir / "report.json").exists():
        raise RuntimeError(f"{cfg.label}: no report (exit {code}); see {log}:\n{text[-2000:]}")
    wall = time.monotonic() - started
    log.with_suffix(".json").write_text(json.dumps({"run_dir": str(run_dir), "wall_s": wall}))
    return run_dir, json.loads((run_dir / "report.json").read_text()), wall


def rerun(cfg: Config, runs_dir: Path) -> tuple[Path, dict[str, Any], float]:
    """A run :func:`run` made before into ``runs_dir`` (``--analyse``)."""
    side = runs_dir / f"{re.sub(r'[^a-z0-9]+', '-', cfg.label.lower())}.json"
    kept = json.loads(side.read_text())
    run_dir = Path(kept["run_dir"])
    return run_dir, json.loads((run_dir / "report.json").read_text()), float(kept["wall_s"])


def nominal_age(sc: Scenario, omega: float) -> float:
    """The sensing age :func:`cluster.sensing.hop_lag` implies (s): its lag less the
    first-order loop's without feed-forward."""
    lag = hop_lag_of(sc, omega) or 0.0
    if sc.knowledge.feedforward == "none":
        lag -= math.atan(omega / sc.gains.kp) / omega
    return lag


def hop_lag_of(sc: Scenario, omega: float) -> float | None:
    from cluster.sensing import hop_lag

    return hop_lag(sc.knowledge, sc.gains.kp, omega, 1.0 / sc.rate)


def stability(ratio: float) -> str:
    """damps / neutral / AMPLIFIES, for a per-hop amplitude ratio."""
    if ratio > 1 + NEUTRAL:
        return "AMPLIFIES"
    return "damps" if ratio < 1 - NEUTRAL else "neutral"


def run_stability(ratio: tuple[float, float, float]) -> str:
    """The run's verdict: AMPLIFIES (or damps) only when the whole interval of its per-hop
    ratio lies beyond the neutral band, else neutral."""
    if ratio[1] > 1 + NEUTRAL:
        return "AMPLIFIES"
    return "damps" if ratio[2] < 1 - NEUTRAL else "neutral"


@dataclass
class Result:
    """One configuration measured."""

    cfg: Config
    ref: str
    sc: Scenario
    pred: Predicted
    meas: Measured
    wall_s: float
    slope: tuple[float, float, float]
    ratio: tuple[float, float, float]
    amp_dev: float
    amp_worst_depth: int
    report: dict[str, Any]
    sim_amp: list[float | None]
    sim_dev: float
    sim_worst_depth: int


def analyse(cfg: Config, run_dir: Path, report: dict[str, Any], wall: float) -> Result:
    ref, _ = reference(cfg)
    sc = resolve_scenario(ref)
    omega = 2 * math.pi / float(sc.raw["trajectory"].get("period", 20.0))
    pred0 = predict(sc, nominal_age(sc, omega), cfg.duration)
    meas = measure(run_dir, sc, pred0, report)
    # the model again with the age the run measured (the leader state each follower used)
    age = meas.age_s if math.isfinite(meas.age_s) else pred0.age_s
    pred = predict(sc, age, cfg.duration)
    depths = [k for k in range(1, len(meas.lag_s)) if meas.lag_s[k] is not None]
    lags = [float(meas.lag_s[k]) for k in depths]  # type: ignore[arg-type]
    cis = [meas.lag_ci[k] for k in depths]
    slope = fit_slope(depths, lags, cis) if len(depths) >= 3 else (math.nan,) * 3  # type: ignore[arg-type]
    ad = [k for k in range(1, len(meas.error_amp)) if meas.error_amp[k]]
    amps = [float(meas.error_amp[k]) for k in ad]  # type: ignore[arg-type]
    ratio = fit_ratio(ad, amps) if len(ad) >= 3 else (math.nan,) * 3
    scale = meas.root_amp / float(sc.raw["trajectory"].get("amplitude", 1.0))
    devs = [(abs(amps[i] / (pred.error_amp[k] * scale) - 1), k) for i, k in enumerate(ad)]
    worst = max(devs) if devs else (math.nan, 0)
    sim = simulated_amplitudes(sc, pred0.settle_s, cfg.duration, omega)
    sdevs = [(abs(amps[i] / float(sim[k]) - 1), k) for i, k in enumerate(ad) if sim[k]]
    sworst = max(sdevs) if sdevs else (math.nan, 0)
    return Result(cfg, ref, sc, pred, meas, wall, slope, ratio, worst[0], worst[1], report,
                  sim, sworst[0], sworst[1])


def linear_range(amplitude: float = 0.3) -> tuple[float, int]:
    """How far the linearised law is from the reference simulator (the nonlinear law) when
    the sine is ``amplitude`` m instead of 1 m: the worst relative difference of the
    spacing-error amplitude over the depths of chain:41 without feed-forward, and its depth.
    The simulator alone (no run): it shows whether a difference at 1 m is the law's second
    order terms (the bearing and distance are nonlinear in the positions)."""
    sc = resolve_scenario(f"chain:41?follower.feedforward=none&trajectory.amplitude={amplitude:g}"
                          "&duration=160")
    omega = 2 * math.pi / float(sc.raw["trajectory"].get("period", 20.0))
    pred = predict(sc, 0.0, 160.0)
    sim = simulated_amplitudes(sc, pred.settle_s, 160.0, omega)
    devs = [(abs(float(v) / pred.error_amp[k] - 1), k) for k, v in enumerate(sim)
            if k and v]
    return max(devs) if devs else (math.nan, 0)


# ---------------------------------------------------------------------------------- page
def _commit() -> str:
    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=REPO, capture_output=True, text=True,
                              check=False).stdout.strip()

    changed = git("status", "--porcelain", "--untracked-files=no")
    dirty = " (with uncommitted changes)" if changed else ""
    return f"`{git('rev-parse', '--short', 'HEAD')}`{dirty}"


def _ci(lo: float, hi: float, digits: int = 3) -> str:
    return f"[{fmt(lo, digits)}, {fmt(hi, digits)}]"


def summary(results: list[Result]) -> list[str]:
    hdr = ["configuration", "hops", "fitted lag/hop (s) [95%]", "model lag/hop (s)", "off by",
           "hop_lag (s)", "off by", "error ratio/hop [95%]", "model ratio/hop",
           "worst amplitude vs model", "vs reference sim", "string stability (model / run)"]
    rows = []
    for r in results:
        hl, ml = r.pred.hop_lag_s, r.pred.model_hop_lag_s
        off = (r.slope[0] / hl - 1) if hl else math.nan
        moff = r.slope[0] / ml - 1
        model_st, run_st = stability(r.pred.ratio), run_stability(r.ratio)
        flag = f"{model_st} / {run_st}" + (" **flagged**" if run_st == "AMPLIFIES" else "")
        rows.append([r.cfg.label, str(r.cfg.n - 1), f"{fmt(r.slope[0], 4)} {_ci(*r.slope[1:], 4)}",
                     fmt(ml, 4), f"{moff:+.1%}" if math.isfinite(moff) else "n/a",
                     fmt(hl, 4) if hl is not None else "n/a",
                     f"{off:+.1%}" if math.isfinite(off) else "n/a",
                     f"{fmt(r.ratio[0], 4)} {_ci(*r.ratio[1:], 4)}", fmt(r.pred.ratio, 4),
                     f"{r.amp_dev:.1%} (depth {r.amp_worst_depth})",
                     f"{r.sim_dev:.1%} (depth {r.sim_worst_depth})", flag])
    return table(hdr, rows).splitlines()


def depth_table(r: Result) -> list[str]:
    m, p = r.meas, r.pred
    scale = m.root_amp / float(r.sc.raw["trajectory"].get("amplitude", 1.0))
    n = len(m.lag_s)
    step = 1 if n <= 14 else 5
    show = sorted({1, 2, 3, *range(step, n, step), n - 1})
    hl = p.hop_lag_s
    rows = []
    for k in show:
        lag, ci, amp = m.lag_s[k], m.lag_ci[k], m.error_amp[k]
        sim = r.sim_amp[k]
        rows.append([str(k),
                     "n/a" if lag is None or ci is None else f"{fmt(lag, 3)} {_ci(*ci)}",
                     fmt(hl * k, 3) if hl is not None else "n/a", fmt(p.lag_s[k], 3),
                     "n/a" if amp is None else fmt(amp * 1000, 1),
                     fmt(p.error_amp[k] * scale * 1000, 1),
                     "n/a" if amp is None else f"{amp / (p.error_amp[k] * scale) - 1:+.1%}",
                     "n/a" if sim is None else fmt(sim * 1000, 1),
                     "n/a" if amp is None or not sim else f"{amp / sim - 1:+.1%}",
                     fmt(m.window_s[k], 0)])
    return table(["depth", "lag behind root (s) [95%]", "hop_lag x depth", "model",
                  "error amplitude (mm)", "model (mm)", "off by", "reference sim (mm)",
                  "off by", "window (s)"], rows).splitlines()


def write(results: list[Result], info: dict[str, str], elapsed: float, quick: bool,
          failed: list[str], made_at: str | None = None) -> None:
    slope_ok = [r for r in results if not r.cfg.amplifying]
    worst_slope = max((abs(r.slope[0] / r.pred.model_hop_lag_s - 1) for r in slope_ok),
                      default=math.nan)
    worst_hl = max((abs(r.slope[0] / r.pred.hop_lag_s - 1) for r in slope_ok
                    if r.pred.hop_lag_s), default=math.nan)
    worst_amp = max((r.amp_dev for r in results), default=math.nan)
    worst_sim = max((r.sim_dev for r in results), default=math.nan)
    lin_dev, lin_depth = linear_range()
    amp_runs = [r for r in results if r.cfg.amplifying]
    flagged = all(stability(r.pred.ratio) == "AMPLIFIES" and run_stability(r.ratio) == "AMPLIFIES"
                  for r in amp_runs)
    others = [r for r in results if not r.cfg.amplifying and run_stability(r.ratio) == "AMPLIFIES"]
    hops = max((r.cfg.n - 1 for r in slope_ok), default=0)
    lines = [
        "# Chains 40 deep: lag and spacing error along a chain",
        "",
        f"Generated by `bench/propagation.py{' --quick' if quick else ''}` from commit "
        f"{_commit()} on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, run alone on "
        f"the machine through `one-at-a-time`: {info['nproc']} x {info['cpu']}, Python "
        f"{info['python']}, {info['zenoh']}, kernel {info['kernel']}; "
        f"{elapsed / 60:.1f} min of runs in all. Every number below was measured in these runs "
        "or computed from their scenarios; none is typed in."
        + (f" The runs were made at commit `{made_at}`; this page measured them again with "
           "`--analyse` (no new runs)." if made_at else "")
        + (" **A `--quick` run: short chains, read it as a smoke test.**" if quick else ""),
        "",
        "Each configuration is one distributed run, `clusterspace run chain:N` (one process "
        "per robot, Zenoh on loopback, a router above 25 robots) on the paper's sine (0.3 m/s "
        "along x, 1 m amplitude, 20 s period), followers 1.5 m north of their leader; its "
        "follower options come from the command line (docs/scenarios.md, *Overrides*).",
        "",
        "## Targets",
        "",
        *[f"- **{f}: the run failed** (no numbers)." for f in failed],
        f"- Lag against depth to {hops} hops, the fitted slope within {SLOPE_TOL:.0%} of the "
        f"linearised law's (*model*): worst {worst_slope:.1%} — "
        f"**{verdict(worst_slope <= SLOPE_TOL)}**. Against `hop_lag`, the documented "
        f"first-order formula, which leaves out transport and the robots' velocity lag: worst "
        f"{worst_hl:.1%}.",
        f"- Spacing-error amplitude at every depth within {AMP_TOL:.0%} of the linearised "
        f"law's: worst {worst_amp:.1%} — **{verdict(worst_amp <= AMP_TOL)}**. Against the "
        f"reference simulator (the nonlinear law on the same chain, no transport, the same "
        f"windows): worst {worst_sim:.1%} — **{verdict(worst_sim <= AMP_TOL)}**. The "
        f"linearised law drops the law's second-order terms (bearing and distance are "
        f"nonlinear in the positions), which grow with the sine's amplitude and add up along "
        f"the chain: on a 0.3 m sine it is within {lin_dev:.1%} of the simulator at every "
        f"depth (worst at depth {lin_depth}; simulator only, chain:41 without feed-forward).",
        f"- The configuration the law predicts amplifies flagged by the run (the per-hop "
        f"ratio's interval above {1 + NEUTRAL:g}), and no other: **"
        + verdict(flagged and bool(amp_runs) and not others) + "**"
        + "".join(f" ({r.cfg.label}: model {fmt(r.pred.ratio, 4)}, run {fmt(r.ratio[0], 4)} "
                  f"{_ci(*r.ratio[1:], 4)})" for r in amp_runs) + ".",
        "",
        "## Summary",
        "",
        *summary(results),
        "",
        "- *fitted lag/hop*: weighted least squares of the lag behind the root against depth "
        "(depths 1..N, an intercept, weights from each lag's interval, the covariance scaled "
        "by the reduced chi-square when above 1). The lags of one chain are correlated along "
        "it, so the interval is on the narrow side.",
        "- *hop_lag*: `cluster.sensing.hop_lag` for the scenario's knowledge and gains (the "
        "documented per-hop lag; it leaves out transport, the robots' velocity lag `tau` and "
        "the integral gain). *model*: the phase lag of one hop of `FollowerLaw` linearised "
        "about its steady state (`cluster.hopresponse.linearised_hop`: sampled at the control "
        "rate, `tau`, the integral, the steady trail across the bearing), with the sensing age "
        "the run measured (the median over followers of the report's `hop_latency_ms` p50: "
        "the age of the leader state each follower used).",
        "- *error ratio/hop*: `exp` of the least-squares slope of log amplitude against depth; "
        "amplitude: of `y_(k-1) - y_k` at the sine's frequency (least squares on cos, sin, a "
        "constant) over the robot's window. *model ratio*: the model's geometric mean over the "
        "chain. *worst amplitude vs model*: the largest relative difference over the depths, "
        "the model scaled by the root's measured amplitude. *vs reference sim*: the same "
        "against `cluster.simulator.simulate` of the same scenario over the same windows.",
        f"- *string stability*: AMPLIFIES above {1 + NEUTRAL:g} per hop, damps below "
        f"{1 - NEUTRAL:g}, neutral between; the run's verdict is AMPLIFIES when its "
        "interval lies above 1.",
        "",
        "Each robot is measured from 20 s plus the lag predicted at its depth plus three "
        "standard deviations of the start-up transient (`3 sqrt(k) / kp`, the slow pole with "
        "an integral gain) to the end of the run: at least two periods of motion settled along "
        "the whole chain above it. Its lag behind the root is the estimator's "
        "(`agents.runs.lag.motion_lag`, 95% block-bootstrap interval widened by the shift's "
        "drift across the window) against the root's "
        "signal shifted by the predicted lag, so a lag of several periods is not taken modulo "
        "the period.",
        "",
    ]
    for r in results:
        lines += [f"## {r.cfg.label}", "",
                  f"`clusterspace run '{r.ref}' --control {r.cfg.control} --duration "
                  f"{r.cfg.duration:g}`: {r.cfg.n} robots ({r.cfg.n - 1} hops), "
                  f"{r.report.get('topology', {}) or 'auto'} topology, {r.wall_s:.0f} s wall; "
                  f"sensing age measured {fmt(r.meas.age_s * 1000, 1)} ms (model input), "
                  f"root amplitude {fmt(r.meas.root_amp, 3)} m.", "",
                  *depth_table(r), ""]
        if r.meas.notes:
            lines += [f"- {n}" for n in r.meas.notes] + [""]
    lines += ["`python bench/propagation.py` regenerates this page (run it through "
              "`one-at-a-time`).", ""]
    OUT.write_text("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="chain:6 and short runs")
    ap.add_argument("--only", type=int, nargs="*", help="indices of the configurations to run")
    ap.add_argument("--keep", type=Path, help="keep the run folders here")
    ap.add_argument("--analyse", type=Path, metavar="DIR",
                    help="measure the runs an earlier --keep DIR kept (no new runs)")
    ap.add_argument("--made-at", metavar="COMMIT",
                    help="with --analyse: the commit the kept runs were made from")
    args = ap.parse_args()
    info = machine_info()
    started = time.monotonic()
    cfgs = configs(args.quick)
    if args.only:
        cfgs = [cfgs[i] for i in args.only]
    keep = args.analyse or args.keep
    runs_dir = (keep or Path(tempfile.mkdtemp(prefix="propagation-"))).resolve()
    runs_dir.mkdir(parents=True, exist_ok=True)
    results = []
    machine = 0.0
    for cfg in cfgs:
        progress(f"[propagation] {cfg.label}: chain:{cfg.n}, {cfg.duration:g} s ...")
        try:
            run_dir, report, wall = (rerun if args.analyse else run)(cfg, runs_dir)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
            progress(f"  FAILED: {exc}")
            continue
        machine += wall
        res = analyse(cfg, run_dir, report, wall)
        progress(f"  slope {fmt(res.slope[0], 4)} s/hop (hop_lag {res.pred.hop_lag_s}), "
                 f"ratio {fmt(res.ratio[0], 4)} (model {fmt(res.pred.ratio, 4)}), worst "
                 f"amplitude {res.amp_dev:.1%}; {wall:.0f} s; {run_dir}")
        results.append(res)
    elapsed = machine if args.analyse else time.monotonic() - started
    write(results, info, elapsed, args.quick, [c.label for c in cfgs
                                              if c.label not in {r.cfg.label for r in results}],
          args.made_at if args.analyse else None)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
