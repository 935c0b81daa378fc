"""``python -m benchmarks [--quick] [--repeat R]``: speed and accuracy, side by side.

Prints Markdown tables, every number measured in this run (docs/benchmarks.md):

1. the plant core (control steps/s at 1, 64 and 1024 envs) beside the numpy reference
   (``benchmarks/numpy_plant.py``), ``scipy.integrate.solve_ivp``
   (``benchmarks/scipy_plant.py``) and the previous kernel;
2. Gymnasium envs: Acrobot-v1 (the peer 2-link env) and, when ``dahl_gym`` registers
   them, the direct and residual envs (``gym.make``) and their vector envs (``gym.make_vec``);
3. ``dahl-gym reproduce`` wall time, cold (fresh numba cache) and warm;
4. accuracy beside speed: each integrator setting's worst L2_T error against a converged
   reference on the paper run and on the lab, randomized, rig-a and rig-b rigs
   (``benchmarks.convergence``), beside its speed on the paper and the lab plant;
5. ``dahl-gym evaluate``'s scoring: one trial per seed against all seeds in one batch;
6. the learner: agent steps/s of SAC's training loop with the previous learner settings,
   issue 32's starting defaults, the same on the JAX backend, and the current defaults, in
   one run (``benchmarks/learner.py``; per CPU second: the ratio to read on a loaded machine).

``--quick`` runs everything once on tiny sizes (the test does), so the numbers mean
nothing but the code cannot rot.
"""

from __future__ import annotations

import os
import platform
import time

from dahl_gym.cli_options import add_flag
from dahl_gym.plant import DEFAULT_SUBSTEPS, ArmPlant

from . import cli_parser, learner, speed
from .convergence import RIGS, SETTINGS, accuracy, rig_accuracy
from .legacy_plant import LEGACY_SUBSTEPS, LegacyArmPlant
from .numpy_plant import NumpyArmPlant

# randomized: seed 0 and the hard draw 4 here (seeds 0-5: python -m benchmarks.convergence --rigs)
_FULL_RIGS = {
    label: rig
    for label, rig in RIGS.items()
    if label != "paper" and (rig[0] != "randomized" or rig[1] in (0, 4))
}
#: The benchmark's sizes, each setting's (full, --quick) side by side.
_SIZES = {
    "num_envs": ((1, 64, 1024), (1, 2, 4)),
    "plant_steps": ({1: 20_000, 64: 2_000, 1024: 300}, {1: 20, 2: 20, 4: 20}),
    "numpy_steps": ({1: 1_000, 64: 300, 1024: 60}, {1: 5, 2: 5, 4: 5}),
    "ivp_steps": (300, 5),
    "gym_steps": (5_000, 20),
    "vector_envs": (64, 2),
    "vector_steps": (300, 5),
    "duration": (10.0, 0.05),
    "rigs": (_FULL_RIGS, {"lab": RIGS["lab"]}),
    "eval_entries": (5, 1),
    "eval_seeds": (5, 2),
    "learner_seconds": (30.0, 0.4),
    "learner_extra": ({}, learner.QUICK_OVERRIDES),
}
FULL = {setting: sizes[0] for setting, sizes in _SIZES.items()}
QUICK = {setting: sizes[1] for setting, sizes in _SIZES.items()}


#: The tables, in the order printed (``--only`` names).
TABLES = ("plant", "gym", "reproduce", "accuracy", "evaluation", "learner")


def rate_text(rate: float) -> str:
    """Steps/s with an SI prefix, three significant digits."""
    for factor, prefix in ((1e6, " M"), (1e3, " k")):
        if rate >= factor:
            return f"{rate / factor:.3g}{prefix}"
    return f"{rate:.3g}"


def ratio_text(a: float, b: float) -> str:
    return f"{a / b:,.0f}x" if a / b >= 10 else f"{a / b:.2g}x"


def plant_table(sizes: dict, repeat: int) -> str:
    """Table 1: the plant core beside its references."""
    rows = []  # (implementation, num_envs, {workload: rate})

    def measure(label: str, n: int, rate_of) -> dict[str, float]:
        rates = {w: rate_of(w) for w in speed.WORKLOADS}
        rows.append((label, n, rates))
        return rates

    numpy_rates = {}
    for n in sizes["num_envs"]:
        steps = sizes["plant_steps"][n]
        measure(f"dahl-gym `ArmPlant.step`, {DEFAULT_SUBSTEPS} sub-step (default)", n,
                lambda w: speed.plant_rate(lambda m: ArmPlant(num_envs=m), n, steps, w, repeat))  # fmt: skip
    big = sizes["num_envs"][-1]
    measure("dahl-gym `ArmPlant.rollout` (one compiled call)", big,
            lambda w: speed.rollout_rate(big, sizes["plant_steps"][big], w, repeat))  # fmt: skip
    measure(f"previous kernel, {LEGACY_SUBSTEPS} sub-steps (old default)", big,
            lambda w: speed.plant_rate(lambda m: LegacyArmPlant(num_envs=m), big, sizes["plant_steps"][big], w, repeat))  # fmt: skip
    for n in sizes["num_envs"]:
        numpy_rates[n] = measure("numpy batched reference (`benchmarks/numpy_plant.py`)", n,
                                 lambda w: speed.plant_rate(lambda m: NumpyArmPlant(num_envs=m), n, sizes["numpy_steps"][n], w, repeat))  # fmt: skip
    ivp = measure("`scipy.integrate.solve_ivp` RK45 per period (`benchmarks/scipy_plant.py`)", 1,
                  lambda w: speed.solve_ivp_rate(sizes["ivp_steps"], w, repeat))  # fmt: skip

    lines = [
        "| plant core: control steps/s, per core | num_envs | paper-run torques | random torques | vs numpy (same num_envs) | vs solve_ivp |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, n, rates in rows:
        paper = rates["paper"]
        vs_numpy = ratio_text(paper, numpy_rates[n]["paper"]) if n in numpy_rates else ""
        lines.append(
            f"| {label} | {n} | {rate_text(paper)} | {rate_text(rates['random'])} | {vs_numpy} | {ratio_text(paper, ivp['paper'])} |"
        )
    return "\n".join(lines)


def gym_table(sizes: dict, repeat: int) -> str:
    """Table 2: environments through the Gymnasium API."""
    lines = [
        "| Gymnasium env, random actions | API | num_envs | steps/s per env, per core | vs Acrobot-v1 |",
        "|---|---|---:|---:|---:|",
    ]
    acrobot = speed.gym_env_rate("Acrobot-v1", sizes["gym_steps"], repeat)
    lines.append(f"| Acrobot-v1 (peer 2-link env) | `gym.make` | 1 | {rate_text(acrobot)} | 1x |")
    try:
        ids = speed.dahl_env_ids()
    except Exception as exc:  # the envs are written elsewhere; report, do not fail
        for kind in ("direct", "residual"):
            lines.append(f"| dahl-gym {kind} env | `gym.make` | 1 | not available ({exc}) | |")
            lines.append(
                f"| dahl-gym {kind} env | `gym.make_vec` | {sizes['vector_envs']} | not available | |"
            )
        return "\n".join(lines)
    cases = [(kind, env_id, "`gym.make`", 1) for kind, env_id in ids.items()]
    cases += [
        (kind, env_id, "`gym.make_vec`", sizes["vector_envs"]) for kind, env_id in ids.items()
    ]
    for kind, env_id, api, n in cases:
        try:
            if n == 1:
                rate = speed.gym_env_rate(env_id, sizes["gym_steps"], repeat)
            else:
                rate = speed.gym_vector_rate(env_id, n, sizes["vector_steps"], repeat)
            cells = f"{rate_text(rate)} | {ratio_text(rate, acrobot)}"
        except Exception as exc:
            cells = f"not available ({type(exc).__name__}: {exc}) |"
        lines.append(f"| {env_id} ({kind}) | {api} | {n} | {cells} |")
    if (
        "residual" in ids
    ):  # the training defaults: + the disturbance observer at every sample, + the gate
        env_id = ids["residual"]
        try:
            rate = speed.gym_env_rate(
                env_id, sizes["gym_steps"], repeat, observe_disturbance=True, residual_gate=0.05
            )
            cells = f"{rate_text(rate)} | {ratio_text(rate, acrobot)}"
        except Exception as exc:
            cells = f"not available ({type(exc).__name__}: {exc}) |"
        lines.append(
            f"| {env_id} (residual, observe_disturbance + residual_gate) | `gym.make` | 1 | {cells} |"
        )
    return "\n".join(lines)


def reproduce_table(quick: bool) -> str:
    """Table 3: ``dahl-gym reproduce`` cold and warm."""
    what = "`dahl-gym --help` (--quick)" if quick else "`dahl-gym reproduce`"
    lines = [f"| {what} | wall time | CPU time |", "|---|---:|---:|"]
    try:
        times = speed.reproduce_times(quick)
    except RuntimeError as exc:
        return "\n".join(lines + [f"| failed: {exc} | | |"])
    labels = {"cold": "cold: fresh numba cache (compiles)", "warm": "warm: cache from the cold run"}
    for key, (wall, cpu) in times.items():
        lines.append(f"| {labels[key]} | {wall:.2f} s | {cpu:.2f} s |")
    return "\n".join(lines)


def accuracy_speed_table(sizes: dict, repeat: int) -> str:
    """Table 4: each integrator setting's accuracy on every rig and its speed.

    Accuracy: the worst |L2_T error| over the four controllers against the scheme at 64
    sub-steps on the same rig (randomized: the worst over its seeds). Speed: the plant
    core at the largest num_envs on the paper plant and on the lab rig's truth plant."""
    from dahl_gym.scenarios import get_scenario

    paper = accuracy(SETTINGS, sizes["duration"])
    rigs = rig_accuracy(SETTINGS, sizes["rigs"], sizes["duration"])
    columns: dict[str, list[str]] = {}  # column -> the rigs it takes the worst of
    for rig in sizes["rigs"]:
        columns.setdefault(rig.split(",")[0], []).append(rig)
    seeds = ", ".join(str(RIGS[r][1]) for r in columns.get("randomized", []))
    heads = [
        f"randomized, seeds {seeds} (worst)" if name == "randomized" else name for name in columns
    ]
    lab = get_scenario("lab").truth_params()
    big = sizes["num_envs"][-1]
    steps = sizes["plant_steps"][big]
    lines = [
        f"| integrator setting | paper | {' | '.join(heads)} | steps/s at {big} envs: paper plant, paper / random torques | lab plant, paper / random torques |",
        "|---|---:|" + "---:|" * len(columns) + "---:|---:|",
    ]
    for label, make in SETTINGS.items():
        cells = [f"{100 * max(map(abs, paper[label].values())):.3f} %"]
        for members in columns.values():
            worst = [rigs[label][r] for r in members]
            cells.append("n/a" if None in worst else f"{100 * max(worst):.3f} %")
        rates = []
        for params in (None, lab):
            if params is not None and not isinstance(make(1), ArmPlant):
                rates.append("n/a")
                continue

            def on(n, make=make, params=params):
                plant = make(n)
                if params is not None:
                    plant.set_params(params)
                return plant

            rates.append(
                " / ".join(
                    rate_text(speed.plant_rate(on, big, steps, w, repeat)) for w in speed.WORKLOADS
                )
            )
        lines.append(f"| {label} | {' | '.join(cells)} | {' | '.join(rates)} |")
    return "\n".join(lines)


def evaluation_table(sizes: dict) -> str:
    """Table 5: evaluation, one trial per seed vs one batched trial (the 10 s paper trial on lab)."""
    times = speed.evaluation_times(sizes["eval_entries"], sizes["eval_seeds"])
    n = sizes["eval_entries"] * sizes["eval_seeds"]
    return "\n".join([
        f"| `evaluate` scoring, {sizes['eval_entries']} baselines x {sizes['eval_seeds']} seeds on lab | CPU time | per trial | speed-up |",
        "|---|---:|---:|---:|",
        f"| one trial per seed (previous) | {times['serial']:.2f} s | {1e3 * times['serial'] / n:.0f} ms | 1x |",
        f"| all seeds of an entry in one batch (now) | {times['batched']:.2f} s | {1e3 * times['batched'] / n:.0f} ms | "
        f"{times['serial'] / max(times['batched'], 1e-9):.1f}x |",
    ])  # fmt: skip


def learner_table(sizes: dict) -> str:
    """Table 6: SAC's training loop under the learner settings of the past and now (benchmarks/learner.py)."""
    from agents.hyperparams import load_hyperparams

    settings = {"previous": learner.PREVIOUS, "issue32": learner.ISSUE_32_START, "now": {}}
    if learner.backend_available("jax"):
        settings["jax256"] = learner.JAX_SAME_NETWORK
    quick = sizes["learner_extra"]
    if quick:  # --quick: the tiny sizes everywhere
        settings = {
            name: {k: v for k, v in hp.items() if k not in quick} for name, hp in settings.items()
        }
    if load_hyperparams("sac").get("backend") == "jax" and "jax256" not in settings:
        return "| learner | not available (sac.yml's backend is jax and sbx-rl is not installed: pip install -e '.[jax]') |\n|---|---|"
    try:
        results = learner.compare(settings, "sac", sizes["learner_seconds"], extra=quick)
    except ImportError as exc:  # the rl extra is optional
        return f"| learner | not available ({exc}) |\n|---|---|"
    hp = load_hyperparams("sac")
    net = (hp.get("policy_kwargs") or {}).get("net_arch")
    labels = {
        "previous": "before fast_learner (`--hp fast_learner=false --hp policy_kwargs.optimizer_kwargs=null`, torch, 256x256)",
        "issue32": "issue 32's start: torch, fast_learner, fused Adam, 256x256, batch 256, UTD 0.25",
        "jax256": "the same learner on the JAX backend (SBX, 256x256)",
        "now": f"current defaults (agents/hyperparams/sac.yml: backend {hp.get('backend', 'torch')}, {net}, "
        f"batch {hp.get('batch_size')}, {hp.get('gradient_steps')} gradient step(s) per {hp.get('n_envs')} agent steps)",
    }
    ref = results["issue32"]
    lines = [
        f"| learner: SAC on `lab,randomized`, {sizes['learner_seconds']:g} s each, same seed, alternating slices | threads "
        "| agent steps | gradient steps | agent steps/s (wall) | per CPU second | vs issue 32's start (per CPU second) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for key in ("previous", "issue32", "jax256", "now"):
        if key not in results:
            continue
        r = results[key]
        lines.append(
            f"| {labels[key]} | {r['threads']} | {r['steps']} | {r['gradient_steps']} | {r['steps_per_s']:.0f} | "
            f"{r['steps_per_cpu_s']:.0f} | {r['steps_per_cpu_s'] / ref['steps_per_cpu_s']:.2f}x |"
        )
    now = results["now"]
    lines.append(f"| learner ratio now / issue 32's start (per CPU second) | | | | | "
                 f"{now['steps_per_cpu_s'] / ref['steps_per_cpu_s']:.2f}x | |")  # fmt: skip
    lines.append(f"| learner ratio now / previous (per CPU second) | | | | | "
                 f"{now['steps_per_cpu_s'] / results['previous']['steps_per_cpu_s']:.2f}x | |")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = cli_parser("benchmarks", __doc__)
    add_flag(parser, "--quick", "tiny sizes, one repeat: checks that everything runs")
    parser.add_argument(
        "--repeat",
        type=int,
        help="timing repeats, best kept (default 3; 1 with --quick)",
    )
    parser.add_argument(
        "--only",
        metavar="TABLE[,TABLE]",
        help=f"only these tables (of: {', '.join(TABLES)}), e.g. --only learner",
    )
    args = parser.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    repeat = args.repeat or (1 if args.quick else 3)
    started = time.perf_counter()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# dahl-gym benchmarks{' (--quick: meaningless sizes)' if args.quick else ''}\n\n"
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"load average {load:.2f} at start. Rates per CPU second of this process (single-threaded), "
        f"best of {repeat}.\n"
    )
    only = None if args.only is None else [t.strip() for t in args.only.split(",") if t.strip()]
    unknown = [t for t in only or [] if t not in TABLES]
    if unknown:
        parser.error(f"--only: unknown table(s) {', '.join(unknown)}; valid: {', '.join(TABLES)}")
    for key, title, table in (
        ("plant", "Plant core", lambda: plant_table(sizes, repeat)),
        ("gym", "Through the Gymnasium API", lambda: gym_table(sizes, repeat)),
        ("reproduce", "Reproduce the paper", lambda: reproduce_table(args.quick)),
        (
            "accuracy",
            f"Accuracy beside speed (paper trial, {sizes['duration']:g} s: worst L2_T error against the converged reference, per rig)",
            lambda: accuracy_speed_table(sizes, repeat),
        ),
        ("evaluation", "Evaluation", lambda: evaluation_table(sizes)),
        ("learner", "Learner", lambda: learner_table(sizes)),
    ):
        if only is None or key in only:
            print(f"## {title}\n\n{table()}\n", flush=True)
    load_end = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"Load average {load_end:.2f} at the end; {time.perf_counter() - started:.0f} s in all.")


if __name__ == "__main__":
    main()
