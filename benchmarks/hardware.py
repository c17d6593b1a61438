"""`make bench`, hardware part: replay and calibrate the MACCEPA-VD on recorded reaches.

The records are the reaching experiments that the paper's authors published (public
repository FrankieWOO/EOC, folder ``matlab/data/multipletrajs1/trajs``; it carries no
licence, so nothing of it is copied here). Point ``COSIM_EOC_DATA`` at that ``trajs``
folder (or at a checkout of the repository) and this script converts trajectories 1-8
of the sets ``constant``, ``optimal`` and ``vardamp`` into cosim's experiment format in
a temporary folder, replays them, calibrates the structure below on the command's own
30 % hold-out and writes a table (``hardware.md``) and a figure (``hardware.png``) to
``--out``. Without the variable it prints one line and exits 0.

The hardware values are the authors' (PWM at 490.2 Hz, gearhead 40, load 25.3 Ω, link
inertia 0.00319 kg·m², viscous friction 0.004 N·m·s/rad, servo bandwidth 25 1/s).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from cosim.models.paper import MACCEPA_RIG

ENV = "COSIM_EOC_DATA"
SETS = ("constant", "optimal", "vardamp")
TRAJECTORIES = range(1, 9)
#: The authors' hardware values, by cosim parameter name [SI].
HARDWARE = MACCEPA_RIG
#: The model structure the records need (see the README's "Recorded experiments").
#: The model structure the records need: S3/S4 on their body diodes, commands outside
#: a declared range clipped as the servos do. The under-driven S1/S2 are modelled by
#: their on-resistance, fitted (a fit with a conduction limit instead, which
#: ``saturation_current`` here would add, reads the current through a sensor gain near
#: 0.5 and loses on held-out records; see the README's "Recorded experiments").
STRUCTURE = {"gate_logic": "diode_s34", "clip_inputs": True}
#: Start values [SI], from fits on trajectories 1-8 of multipletrajs1 (each run of this
#: script from the previous one's values: hobby-servo datasheet values first, then
#: with the drum radius freed); the fit moves them all.
START = {
    "link.inertia": 0.00211,
    "link.servo_bandwidth": 17.9,
    "link.servo_dead_time": 0.0,
    "link.servo_slew_time": 0.114,
    "link.servo_offset": 0.0586,
    "link.coulomb_friction": 0.0097,
    "link.servo_damping_ratio": 0.257,
    "link.spring_constant": 133.0,
    "link.drum_radius": 0.0364,
    "S2_Q1.on_resistance": 11.2,
    "S1_Q1.on_resistance": 0.01,
    "sensor.load.i.bias": 0.00134,
    "sensor.load.i.gain": 0.807,
    "sensor.load.i.dead_zone": 0.0063,
    "sensor.load.i.saturation": 0.0209,
}
#: Names fitted by default.
FIT = [
    "link.inertia",
    "link.friction",
    "link.servo_bandwidth",
    "link.servo_dead_time",
    "link.servo_slew_time",
    "link.servo_offset",
    "link.coulomb_friction",
    "link.servo_damping_ratio",
    "link.spring_constant",
    "link.drum_radius",
    "S1_Q1.on_resistance",
    "S2_Q1.on_resistance",
    "sensor.load.i.bias",
    "sensor.load.i.gain",
    "sensor.load.i.dead_zone",
    "sensor.load.i.saturation",
]
#: Reading resolution of the current logger [mA] (its values step by 0.1 mA).
CURRENT_QUANTUM_MA = 0.1


def trajs_folder(root: Path) -> Path:
    """The folder with the three sets, given it or a checkout of the repository."""
    for cand in (
        root,
        root / "matlab/data/multipletrajs1/trajs",
        root / "data/multipletrajs1/trajs",
    ):
        if all((cand / s / "command").is_dir() for s in SETS):
            return cand
    raise SystemExit(f"{ENV}: no constant/optimal/vardamp command folders under it")


def experiment_toml(system: str) -> str:
    """The experiment file shared by every converted record."""
    params = "\n".join(f'"{k}" = {v!r}' for k, v in HARDWARE.items())
    structure = "\n".join(
        f"{k} = {json.dumps(v) if not isinstance(v, bool) else str(v).lower()}"
        for k, v in STRUCTURE.items()
    )
    return f"""system = "{system}"

[parameters]
{params}

[structure]
{structure}

[inputs]
file = "command.csv"
time = "t"
hold = "zoh"
columns = {{ u1 = "u1", u2 = "u2", u = "u3" }}

[measured]
file = "record.csv"
time = "header"
"link.q" = {{ column = "joint_position", unit = "rad" }}
"load.i" = {{ column = "rege_current", unit = "mA", bias = "fit", gain = "fit", \
dead_zone = "fit", saturation = "fit", quantum = {CURRENT_QUANTUM_MA} }}

[initial_state]
# At rest: the equilibrium servo where the joint is, the pretension at its command.
"link.theta1" = "link.q"
"link.theta2" = "u2"
"""


def convert(trajs: Path, out: Path, system: str = "maccepa_vd", trajectories=TRAJECTORIES) -> Path:
    """Write the records of ``trajectories`` of each set as a cosim data set under
    ``out`` (one folder per record)."""
    text = experiment_toml(system)
    for s in SETS:
        for k in trajectories:
            folder = out / f"{s}_{k:02d}"
            folder.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(trajs / s / "command" / f"traj{k}.csv", folder / "command.csv")
            shutil.copyfile(trajs / s / "record" / f"record_traj{k}.csv", folder / "record.csv")
            (folder / "experiment.toml").write_text(text, encoding="utf-8")
    return out


def figure(cal, data, path: Path, n: int = 3) -> None:
    """Measured and simulated joint and current: ``n`` fitted and ``n`` held-out records."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = [("fitted", e) for e in cal.train_names[:n]]
    picks += [("held out", e) for e in cal.holdout_names[:n]]
    fig, axes = plt.subplots(2, len(picks), figsize=(3.2 * len(picks), 5.2), squeeze=False)
    for j, (kind, name) in enumerate(picks):
        rep = cal.train if kind == "fitted" else cal.holdout
        for i, (sig, scale, unit) in enumerate((("link.q", 1, "rad"), ("load.i", 1e3, "mA"))):
            t, y, pm, pb = rep.traces[name][sig]
            ax = axes[i, j]
            ax.plot(t, y * scale, ".", ms=1.5, color="0.5", label="measured")
            ax.plot(t, pm * scale, lw=1.2, label="model")
            ax.plot(t, pb * scale, lw=0.8, ls="--", label="baseline")
            ax.set_title(f"{name} ({kind})", fontsize=8)
            ax.set_ylabel(f"{sig} [{unit}]", fontsize=8)
            ax.tick_params(labelsize=7)
        axes[1, j].set_xlabel("t [s]", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="report/hardware", help="folder for table and figure")
    parser.add_argument("--holdout", type=float, default=0.3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fit", default=",".join(FIT), help="names to fit")
    parser.add_argument("--starts", type=int, default=1, help="starts of the fit")
    parser.add_argument(
        "--max-nfev",
        type=int,
        default=15,
        help="least-squares steps per start, Jacobians not counted (a bound for make bench)",
    )
    parser.add_argument("--keep", default=None, help="keep the converted data set here")
    parser.add_argument(
        "--validate",
        default="9-16",
        metavar="FIRST-LAST",
        help="also replay the fitted model on these other trajectories of each set (9-16)",
    )
    parser.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: all)"
    )
    parser.add_argument(
        "--checkpoint", default=None, help="JSON file: the best values so far, and a warm start"
    )
    args = parser.parse_args(argv)
    if args.validate:
        try:
            trajectory_range(args.validate)
        except ValueError:
            parser.error(f"--validate {args.validate!r}: FIRST-LAST trajectory numbers, e.g. 9-16")
    src = os.environ.get(ENV)
    if not src:
        print(f"hardware: skipped ({ENV} is not set; see benchmarks/hardware.py)")
        return 0
    from cosim.calibration import calibrate, replay, run_pool
    from cosim.experiments import load

    trajs = trajs_folder(Path(src))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        root = convert(trajs, Path(args.keep or tmp) / "multipletrajs1")
        data = load(root)
        t0 = time.perf_counter()
        pool = run_pool(args.jobs)
        try:
            rep = replay(data, pool=pool)
        finally:
            if pool is not None:
                pool.shutdown()
        t_replay = time.perf_counter() - t0
        t0 = time.perf_counter()
        names = [n for n in args.fit.split(",") if n]
        start, progress = dict(START), None
        if args.checkpoint:
            start, progress = checkpoint(Path(args.checkpoint), names, start)
        cal = calibrate(
            data,
            names,
            holdout=args.holdout,
            seed=args.seed,
            start=start,
            starts=args.starts,
            max_nfev=args.max_nfev,
            verbose=2,
            progress=progress,
            jobs=args.jobs,
        )
        t_cal = time.perf_counter() - t0
        figure(cal, data, out / "hardware.png")
        other = validate(trajs, Path(tmp) / "other", args.validate, cal, args.jobs)
    text = report(rep, cal, t_replay, t_cal, other)
    (out / "hardware.md").write_text(text, encoding="utf-8")
    (out / "hardware.json").write_text(json.dumps(cal.to_dict(), indent=1), encoding="utf-8")
    print(text)
    print(f"figure: {out / 'hardware.png'}")
    return 0 if cal.to_dict()["converged"] else 1


def checkpoint(path: Path, names: list[str], start: dict[str, float]):
    """A warm start from ``path`` if it exists, and a callback that keeps the best
    values evaluated in it (a long fit interrupted is resumed from them)."""
    if path.is_file():
        saved = json.loads(path.read_text(encoding="utf-8"))
        start = {**start, **{n: v for n, v in saved["values"].items() if n in names}}
    best = [float("inf")]

    def progress(x, cost: float) -> None:
        if cost < best[0]:
            best[0] = cost
            values = dict(zip(names, map(float, x), strict=True))
            path.write_text(json.dumps({"cost": cost, "values": values}), encoding="utf-8")

    return start, progress


def trajectory_range(span: str) -> range:
    """``"9-16"`` (or ``"9"``) as the trajectory numbers it names; ValueError if it is
    not FIRST-LAST with 1 <= FIRST <= LAST."""
    first, _, last = span.partition("-")
    a, b = int(first), int(last or first)
    if not 1 <= a <= b:
        raise ValueError(span)
    return range(a, b + 1)


def validate(trajs: Path, folder: Path, span: str | None, cal, jobs: int):
    """The fitted model's replay of other trajectories ``span`` ("9-16"), or None."""
    if not span:
        return None
    from cosim.calibration import replay, run_pool
    from cosim.experiments import load

    data = load(convert(trajs, folder, trajectories=trajectory_range(span)))
    values = {n: f["value"] for n, f in cal.fitted.items()}
    pool = run_pool(jobs)
    try:
        return span, replay(data, values, pool=pool)
    finally:
        if pool is not None:
            pool.shutdown()


def report(rep, cal, t_replay: float, t_cal: float, other=None) -> str:
    """The table: replay before the fit, then the calibration (fitted against held out)."""
    d = cal.to_dict()
    lines = ["# MACCEPA-VD records: replay and calibration", ""]
    lines += ["| | joint RMS [rad] | current RMS [mA] |", "|---|---|---|"]
    for label, errs in (
        ("replay, hardware values", rep.model),
        ("replay, lag baseline", rep.baseline),
        ("calibrated, fitted records", d["train"]),
        ("calibrated, held-out records", d["holdout"]),
        ("lag baseline, held-out records", d["baseline"]),
    ):
        if errs:
            lines.append(f"| {label} | {errs['link.q']:.4f} | {1e3 * errs['load.i']:.3f} |")
    if other is not None:
        span, o = other
        flag = "" if o.trusted else " (NOT TRUSTED: an engine flagged a run)"
        for label, errs in (
            (f"calibrated, trajectories {span}{flag}", o.model),
            (f"lag baseline, trajectories {span}", o.baseline),
        ):
            lines.append(f"| {label} | {errs['link.q']:.4f} | {1e3 * errs['load.i']:.3f} |")
    lines += ["", "| fitted | value | ± 95 % | note |", "|---|---|---|---|"]
    for n, f in d["fitted"].items():
        lines.append(f"| {n} | {f['value']:.5g} | {f['ci95']:.3g} | {f.get('note', '')} |")
    lines += ["", f"converged: {d['converged']} ({d['reason']})", f"nfev: {d['nfev']}"]
    lines += [f"replay {t_replay:.1f} s, calibration {t_cal:.1f} s (wall)"]
    lines += [f"held out: {', '.join(d['experiments']['holdout'])}"]
    if d.get("clipped"):
        lines += [f"commands clipped to the declared range: {d['clipped']}"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
