"""``dahl-gym tune``: from an arm to its best controller, by one command (docs/tune.md).

:class:`Tuner` runs seven stages in order against one arm (``udp://HOST:PORT``: a real arm
or ``dahl-gym serve``; or ``sim``: the emulator of a scenario in lockstep, started here):

1. ``identify``  the identification (:func:`dahl_gym.identification.report.identify`) -> DIR/model.yaml
2. ``ranges``    rigs around the identified model, by :mod:`agents.tune.ranges`' rule -> DIR/scenario.yaml
3. ``classical``   the tuned classical reference on those rigs (:mod:`agents.tune.classical`)
4. ``feedforward`` a feed-forward on top of it learned on the arm: the observer's d_hat on
                   training references regressed on state and reference, in rounds
                   (:mod:`agents.tune.feedforward`) -> DIR/feedforward.npz
5. ``train``       SAC residuals on top of that controller in simulation, several seeds (``agents.sweep``),
                   the seed chosen on the validation rigs only
6. ``finetune``    the chosen policy fine-tuned on the arm for the rest of the arm budget (``agents.finetune``)
7. ``accept``      the candidates (the policy, the feed-forward) vs classical on held-out references on
                   the arm, paired, Bonferroni over the candidates (:mod:`agents.tune.acceptance`)
8. ``outputs``     DIR/summary.json, DIR/report.md (+ figures/), DIR/policy.npz when a policy is deployed

The state is DIR/tune.json, written after every stage: a rerun continues after the last
finished stage (a stage interrupted by Ctrl-C starts again, except training, whose runs
resume from their checkpoints, and fine-tuning, which continues from its saved model for
the arm time left). The arm is at zero torque whenever no stage drives it.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dahl_gym.params import SAMPLE_PERIOD

STAGES = (
    "identify",
    "ranges",
    "classical",
    "feedforward",
    "train",
    "finetune",
    "accept",
    "outputs",
)
#: the stages whose 1 ms loop runs in the tune process itself (--client-cpus, --client-rt-priority)
ARM_LOOP_STAGES = ("identify", "feedforward", "accept")
STATE_FILE = "tune.json"
FORMAT = "dahl-gym-tune/1"
#: arm seconds the identification takes at most (docs/identification.md: 149 s, up to 185 s)
IDENTIFY_ARM_S = 185.0
#: rough wall-clock rates for the ETAs: agent steps/s of one training worker, and wall s per
#: arm s of the lockstep stages, as measured on this project's shared 2-core machine under
#: load (a tiny run on rig-c: identification 1.13, fine-tuning 2.7, acceptance 1.55)
TRAIN_STEPS_PER_S = 150.0
LOCKSTEP_WALL_PER_ARM_S = {"identify": 1.15, "feedforward": 1.3, "finetune": 2.7, "accept": 1.55}
FINETUNE_LEARNING_RATE = (
    3e-4  # README "Fine-tuning on the arm": chosen on rig-e, validation episodes only
)
MIN_FINETUNE_MINUTES = 0.5


class TuneError(ValueError):
    """Bad input or a stage that cannot go on (the message says which and why)."""


class TuneArmFault(RuntimeError):
    """The arm side faulted or failed during a stage (exit 1); the state is saved."""


class TuneInterrupted(Exception):
    """Ctrl-C: the stage stopped with the arm at zero torque; the state is saved."""


@dataclass
class TuneConfig:
    """The options of ``dahl-gym tune`` (``--help`` says each)."""

    backend: str
    out: str
    scenario: str | None = None  # --backend sim: the emulated rig
    arm_minutes: float = 20.0  # everything on the arm: identification, fine-tuning, acceptance
    sim_steps: int = 120_000  # per seed
    seeds: int = 3
    seed: int = 0
    workers: int = 2
    reference: str = "sines-heldout"  # the training family (held out: never the paper trajectory)
    acceptance_count: int = 6
    feedforward_references: int = 8  # training references of the feed-forward stage (0: none)
    feedforward_iterations: int = 2  # its fits, each tried on every reference (rounds: + 1)
    hp: dict = field(default_factory=dict)  # training overrides (tests: tiny)
    finetune: dict = field(
        default_factory=dict
    )  # FinetuneConfig overrides (tests: learning_starts)
    progress: bool = True
    timeout: float = 5.0
    stop_after: str | None = None  # end after this stage (state saved; a rerun continues)
    client_cpus: tuple | None = (
        None  # the arm stages' loop pinned to these CPUs (e.g. (1,) beside `serve --cpu 0`)
    )
    client_rt_priority: int | None = (
        None  # ... and at this SCHED_FIFO priority (below the server's)
    )

    def validate(self) -> None:
        if self.stop_after is not None and self.stop_after not in STAGES:
            raise TuneError(
                f"--stop-after must be a stage ({', '.join(STAGES)}), got {self.stop_after!r}"
            )
        if self.backend != "sim" and not str(self.backend).startswith("udp://"):
            raise TuneError(f"--backend must be sim or udp://HOST:PORT, got {self.backend!r}")
        if self.backend == "sim" and not self.scenario:
            raise TuneError("--backend sim needs --scenario NAME|FILE (the rig to emulate)")
        if self.backend != "sim" and self.scenario:
            raise TuneError("--scenario is for --backend sim (a server runs its own rig)")
        p = self.client_rt_priority
        if p is not None and (isinstance(p, bool) or not isinstance(p, int) or not 1 <= p <= 99):
            raise TuneError(f"--client-rt-priority must be a SCHED_FIFO priority 1-99, got {p!r}")
        cpus = self.client_cpus
        if cpus is not None and (
            not cpus
            or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in cpus)
        ):
            raise TuneError(f"--client-cpus must be CPU numbers >= 0 (e.g. 0 or 0,1), got {cpus!r}")
        for name in ("arm_minutes",):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TuneError(f"--{name.replace('_', '-')} must be a number > 0, got {v!r}")
        ff = self.feedforward_references
        if isinstance(ff, bool) or not isinstance(ff, int) or ff < 0 or ff == 1:
            raise TuneError(
                f"--feedforward-references must be 0 (no feed-forward) or a whole number >= 2, got {ff!r}"
            )
        for name in ("sim_steps", "seeds", "workers", "acceptance_count", "feedforward_iterations"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int)
                or v < (2 if name == "acceptance_count" else 1)
            ):
                raise TuneError(
                    f"--{name.replace('_', '-')} must be a whole number >= {2 if name == 'acceptance_count' else 1}, got {v!r}"
                )
        from dahl_gym.envs.references import HELDOUT_REFERENCES

        if self.reference not in HELDOUT_REFERENCES:
            raise TuneError(
                f"--reference must be a held-out family ({', '.join(HELDOUT_REFERENCES)}), got {self.reference!r}"
            )
        if self.arm_minutes * 60.0 < self.minimum_arm_s():
            raise TuneError(f"--arm-minutes {self.arm_minutes:g}: the identification (up to {IDENTIFY_ARM_S:.0f} s), the "
                            f"feed-forward ({self.feedforward_arm_s():.0f} s) and the acceptance "
                            f"({self.acceptance_arm_s():.0f} s) alone need {self.minimum_arm_s() / 60:.1f} min")  # fmt: skip

    def acceptance_arm_s(self) -> float:
        """The classical controller and each candidate (the policy, the feed-forward) once per reference."""
        return (2 + (self.feedforward_references > 0)) * self.acceptance_count * 10.0

    def feedforward_arm_s(self) -> float:
        from .feedforward import arm_seconds

        return arm_seconds(self.feedforward_references, self.feedforward_iterations)

    def minimum_arm_s(self) -> float:
        return IDENTIFY_ARM_S + self.feedforward_arm_s() + self.acceptance_arm_s()

    def key(self) -> dict:
        """What a rerun must agree on to continue a run folder."""
        return {
            "backend": "sim" if self.backend == "sim" else "udp",
            "scenario": self.scenario,
            "seed": self.seed,
        }


def _clock(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    return f"{int(seconds // 60)}:{int(seconds % 60):02d}"


def _finite(obj):
    """``obj`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, data) -> None:
    """Strict JSON (no NaN), written atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_finite(data), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


class Tuner:
    """One ``dahl-gym tune`` run (see the module docstring); :meth:`run` returns the exit code."""

    def __init__(self, config: TuneConfig, log=None) -> None:
        config.validate()
        self.cfg = config
        self.out = Path(config.out)
        self._log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.state = self._load_state()
        if config.scenario is not None:
            from dahl_gym.params import ParameterError
            from dahl_gym.scenarios import get_scenario

            try:
                get_scenario(config.scenario)
            except (ParameterError, ValueError, OSError) as exc:
                raise TuneError(f"--scenario: {exc}") from None
        self.server = None
        self.uri = config.backend
        self._wall_start = time.monotonic()

    # --- the state ------------------------------------------------------------------------
    def _load_state(self) -> dict:
        out, cfg = self.out, self.cfg
        if out.exists() and not out.is_dir():
            raise TuneError(f"--out {out}: is a file; give a folder")
        state_path = out / STATE_FILE
        if state_path.is_file():
            try:
                state = json.loads(state_path.read_text())
            except ValueError as exc:
                raise TuneError(
                    f"--out {out}: {STATE_FILE} is not readable ({exc}); give a new folder"
                ) from None
            if state.get("format") != FORMAT:
                raise TuneError(
                    f"--out {out}: {STATE_FILE} is not a dahl-gym tune state ({state.get('format')!r})"
                )
            if state["config"]["key"] != cfg.key():
                raise TuneError(f"--out {out} holds a tune run of {state['config']['key']}, not of {cfg.key()}: "
                                "rerun with the same backend, scenario and seed to continue it, or give a new folder")  # fmt: skip
            # budgets may change between sessions (the stages left use the new ones): each session is on record
            state.setdefault("sessions", [dict(state["config"])])
            state["config"] = {**asdict(cfg), "key": cfg.key()}
            state["sessions"].append(dict(state["config"]))
            return state
        if out.is_dir() and any(out.iterdir()):
            raise TuneError(
                f"--out {out}: the folder holds other files and no tune run ({STATE_FILE}); give a new or empty folder"
            )
        return {
            "format": FORMAT,
            "config": {**asdict(cfg), "key": cfg.key()},
            "stages": {},
            "arm_s": 0.0,
            "wall_s": 0.0,
        }

    def _save(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        write_json(self.out / STATE_FILE, self.state)

    def done(self, stage: str) -> bool:
        return bool(self.state["stages"].get(stage, {}).get("done"))

    @property
    def arm_s_left(self) -> float:
        return self.cfg.arm_minutes * 60.0 - float(self.state["arm_s"])

    # --- the arm -----------------------------------------------------------------------
    def _start_backend(self) -> None:
        if self.cfg.backend == "sim":
            from dahl_gym.hardware.launch import ServerProcess

            self.server = ServerProcess(["--mode", "lockstep", "--scenario", str(self.cfg.scenario), "--lockstep-timeout", "120",
                                         "--seed", str(self.cfg.seed)]).start()  # fmt: skip
            self.uri = self.server.uri
        self._check_arm()

    def _check_arm(self) -> None:
        """The arm answers (HELLO) before anything moves it."""
        from dahl_gym import ArmError, open_arm

        try:
            arm = open_arm(self.uri, timeout=self.cfg.timeout)
        except (ArmError, OSError, ValueError) as exc:
            raise TuneError(
                f"--backend {self.cfg.backend}: the arm does not answer: {exc}"
            ) from None
        arm.close()

    def _stop_backend(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    @contextlib.contextmanager
    def _placed(self, stage: str):
        """The arm stages whose loop runs in this process (identify, feedforward, accept) run
        pinned and at SCHED_FIFO as ``--client-cpus`` / ``--client-rt-priority`` say, and the
        process is put back after each, so the training workers it starts are not; fine-tuning
        places its own actor the same way (:meth:`_stage_finetune`)."""
        from dahl_gym.hardware.placement import placed

        cpus, priority = self.cfg.client_cpus, self.cfg.client_rt_priority
        if stage not in ARM_LOOP_STAGES or (cpus is None and priority is None):
            yield
            return
        with placed(cpus, priority) as problems:
            for problem in problems:
                self._log(f"tune: warning: {stage}: {problem}; the loop runs unplaced")
            yield

    def _open_arm(self):
        from dahl_gym import open_arm

        return open_arm(self.uri, timeout=self.cfg.timeout)

    def _lockstep(self) -> bool:
        return self.cfg.backend == "sim"

    # --- progress -------------------------------------------------------------------------
    def _eta(self, stage: str) -> tuple[float, float]:
        """(arm s, wall s) a stage is expected to take (rough: see the constants)."""
        cfg = self.cfg
        arm = {"identify": 160.0, "feedforward": cfg.feedforward_arm_s(),
               "finetune": max(self.arm_s_left - cfg.acceptance_arm_s(), 0.0),
               "accept": cfg.acceptance_arm_s()}.get(stage, 0.0)  # fmt: skip
        if stage == "train":
            wall = cfg.sim_steps * cfg.seeds / min(cfg.workers, cfg.seeds) / TRAIN_STEPS_PER_S
        elif stage == "classical":
            wall = (
                45 * 8.0
            )  # tune_classical: 45 candidates, one batched 8-row episode each (~3 s idle, more under load)
        elif arm:
            wall = arm * (LOCKSTEP_WALL_PER_ARM_S.get(stage, 1.0) if self._lockstep() else 1.05)
        else:
            wall = 2.0
        return arm, wall

    def _announce(self, i: int, stage: str) -> None:
        arm, wall = self._eta(stage)
        self._log(f"tune: stage {i + 1}/{len(STAGES)} {stage}: ETA arm {_clock(arm)}, wall ~{_clock(wall)} "
                  f"(arm time used {_clock(self.state['arm_s'])} of {_clock(self.cfg.arm_minutes * 60)})")  # fmt: skip

    # --- the run --------------------------------------------------------------------------
    def run(self) -> int:
        """Run (or continue) the stages; 0 when finished, 130 after Ctrl-C (state saved)."""
        try:
            self._start_backend()  # the arm answers before anything is written or moved
            self._save()
            for i, stage in enumerate(STAGES):
                if self.done(stage):
                    self._log(f"tune: stage {i + 1}/{len(STAGES)} {stage}: done earlier, kept")
                    continue
                self._announce(i, stage)
                t0 = time.monotonic()
                arm0 = float(self.state["arm_s"])
                spent = self.state.setdefault("stage_time", {}).setdefault(
                    stage, {"arm_s": 0.0, "wall_s": 0.0}
                )
                try:
                    with self._placed(stage):
                        result = getattr(self, f"_stage_{stage}")()
                finally:  # every session's share, interrupted ones included
                    self.state["wall_s"] = float(self.state["wall_s"]) + time.monotonic() - t0
                    spent["wall_s"] += time.monotonic() - t0
                    spent["arm_s"] += float(self.state["arm_s"]) - arm0
                    self._save()
                self.state["stages"][stage] = {**result, "done": True, "wall_s": round(spent["wall_s"], 2),
                                               "arm_s": round(spent["arm_s"], 3)}  # fmt: skip
                self._save()
                self._log(f"tune: stage {i + 1}/{len(STAGES)} {stage}: done in wall {_clock(time.monotonic() - t0)}, "
                          f"arm {_clock(float(self.state['arm_s']) - arm0)}")  # fmt: skip
                if stage == self.cfg.stop_after and stage != STAGES[-1]:
                    self._log(
                        f"tune: stopped after {stage} (--stop-after); rerun without it to continue"
                    )
                    return 0
        except (KeyboardInterrupt, TuneInterrupted):
            self._save()
            self._log(f"\ntune: interrupted; the arm is at zero torque and the state is saved in {self.out / STATE_FILE}: "
                      "rerun the same command to continue")  # fmt: skip
            return 130
        finally:
            self._stop_backend()
        deployed = self.state["stages"]["outputs"]["deployed"]
        self._log(
            f"tune: deployed {deployed if isinstance(deployed, str) else deployed['controller']}"
            + (
                f" with {deployed['feedforward']}"
                if isinstance(deployed, dict) and deployed.get("feedforward")
                else ""
            )
            + f"; {self.out / 'report.md'}"
        )
        return 0

    # --- 1. identify ------------------------------------------------------------------------
    def _stage_identify(self) -> dict:
        from dahl_gym.identification.fits import IdentificationError
        from dahl_gym.identification.report import identify

        folder = self.out / "identification"
        arm = self._open_arm()
        try:
            try:
                model = identify(arm, out=folder, seed=self.cfg.seed, progress=self.cfg.progress,
                                 source={"backend": self.cfg.backend, "scenario": self.cfg.scenario, "seed": self.cfg.seed,
                                         "by": "dahl-gym tune"})  # fmt: skip
            except IdentificationError as exc:
                raise TuneError(
                    f"the identification failed, nothing else ran on the arm: {exc}"
                ) from None
        finally:
            arm.close()
            self.state["arm_s"] = float(self.state["arm_s"]) + _logged_seconds(folder / "data")
        shutil.copyfile(folder / "model.yaml", self.out / "model.yaml")
        validation = {
            k: v
            for k, v in model.validation.items()
            if k in ("torque_rms_relative", "open_loop_velocity_rms_relative")
        }
        identified = sum(1 for e in model.estimates().values() if e.source == "identified")
        return {
            "model": "model.yaml",
            "folder": "identification",
            "validation": validation,
            "identified_parameters": identified,
        }

    # --- 2. ranges ------------------------------------------------------------------------------
    def _stage_ranges(self) -> dict:
        import yaml

        from dahl_gym.identification.sensing_lag import fit_velocity_lag_folder
        from dahl_gym.scenarios import get_scenario

        from .ranges import scenario_around

        lag = fit_velocity_lag_folder(self.out / "identification" / "data")
        data, rows = scenario_around(
            "model.yaml", self.out / "model.yaml", name=f"around-{self.out.name}", lag=lag
        )
        text = ("# Rigs around the identified model (DIR/model.yaml), written by dahl-gym tune; the ranges come from\n"
                "# the identification's own uncertainty by the rule of agents/tune/ranges.py (docs/tune.md).\n")  # fmt: skip
        path = self.out / "scenario.yaml"
        path.write_text(
            text + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=110)
        )
        get_scenario(path)  # it loads
        return {"scenario": "scenario.yaml", "rows": rows,
                "velocity_lag": {"tau": list(lag.tau), "noise": list(lag.noise),
                                 "unfiltered_noise": list(lag.unfiltered_noise)}}  # fmt: skip

    # --- 3. classical ---------------------------------------------------------------------------
    def _stage_classical(self) -> dict:
        from .classical import tune_classical_reference

        lag = self.state["stages"]["ranges"].get(
            "velocity_lag"
        )  # absent in a run folder from before it
        choice = tune_classical_reference(str(self.out / "model.yaml"), str(self.out / "scenario.yaml"), self.cfg.reference,
                                          progress=self.cfg.progress, velocity_lag=None if lag is None else lag["tau"])  # fmt: skip
        return {"choice": choice}

    def classical_choice(self) -> dict:
        return self.state["stages"]["classical"]["choice"]

    # --- 4. feedforward -------------------------------------------------------------------------
    def _feedforward_factory(self):
        """``make(table=, record=)``: the tuned classical controller with a feed-forward table."""
        from baselines.feedforward import FeedForward

        from .classical import classical_controller

        choice, model = self.classical_choice(), str(self.out / "model.yaml")

        def make(table=None, weights=None, record=False):
            c = classical_controller(choice, model)
            return FeedForward(c.baseline, table=table, weights=weights, record=record, gain=c.gain,
                               residual_scale=c.residual_scale,
                               torque_limit=c.torque_limit, **c.dob_options())  # fmt: skip

        return make

    def _stage_feedforward(self) -> dict:
        cfg = self.cfg
        if cfg.feedforward_references == 0:
            return {"skipped": "--feedforward-references 0"}
        from baselines.feedforward import save_feedforward

        from .classical import classical_controller
        from .feedforward import feedforward_references, learn_feedforward

        c = classical_controller(self.classical_choice(), str(self.out / "model.yaml"))
        references = feedforward_references(cfg.feedforward_references, cfg.reference)

        def on_trial(seconds):
            self.state["arm_s"] = float(self.state["arm_s"]) + seconds
            self._save()

        arm = self._open_arm()
        try:
            lowpass = (c.observer_bandwidth, c.filter_bandwidth, arm.dt)
            result = learn_feedforward(arm, self._feedforward_factory(), references, cfg.feedforward_iterations, lowpass,
                                       self.out / "feedforward", on_trial=on_trial, log=self._log)  # fmt: skip
        except RuntimeError as exc:
            raise TuneArmFault(f"feed-forward: {exc}") from None
        finally:
            arm.close()
        record = {k: v for k, v in result.items() if k != "weights"}
        record.update(
            references_count=cfg.feedforward_references, iterations=cfg.feedforward_iterations
        )
        save_feedforward(self.out / "feedforward.npz", result["weights"], **record)
        return {**record, "file": "feedforward.npz"}

    # --- 5. train -------------------------------------------------------------------------------
    def _sweep_config(self) -> dict:
        from agents.sweep import DEFAULTS

        cfg = self.cfg
        choice = self.classical_choice()
        scenario = str(self.out / "scenario.yaml")
        return {**DEFAULTS, "out": str(self.out / "train"), "seeds": [cfg.seed + i for i in range(cfg.seeds)],
                "baselines": [choice["controller"].removesuffix("+dob")], "algos": ["sac"], "scenarios": [scenario],
                "eval_scenario": scenario, "reference": cfg.reference, "steps": cfg.sim_steps,
                "hp": {"compensate_disturbance": True, **cfg.hp},  # K_O, K_F, P: the model file's dob: section
                "variants": {"dob": {"model": str(self.out / "model.yaml")}}, "workers": min(cfg.workers, cfg.seeds)}  # fmt: skip

    def _stage_train(self) -> dict:
        from agents.sweep import SweepInterrupted, run_sweep

        config = self._sweep_config()
        try:
            result = run_sweep(config, log=self._log, bar=self.cfg.progress)
        except SweepInterrupted:
            raise TuneInterrupted from None
        runs = []
        for s in result["runs"]:
            runs.append({"run": s["run_dir"], "seed": s["seed"], "steps": s["steps"], "best_validation_l2t": s["best_validation_l2t"],
                         "baseline_validation_l2t": s["baseline_validation_l2t"], "dtau_ratio": s.get("best_validation_dtau_ratio"),
                         "wall_s": s.get("wall_s_total")})  # fmt: skip
        chosen = min(
            runs,
            key=lambda r: (
                r["best_validation_l2t"] if r["best_validation_l2t"] is not None else math.inf
            ),
        )
        from agents.training import load_run_policy

        load_run_policy(chosen["run"], "best").save(self.out / "candidate_sim.npz")
        return {"runs": runs, "chosen": chosen, "rule": "the seed with the lowest best validation L2_T (the scenario's "
                "validation rigs, held-out references; the arm and the paper trajectory never seen)"}  # fmt: skip

    # --- 6. finetune ----------------------------------------------------------------------------
    def _stage_finetune(self) -> dict:
        from agents.finetune.learner import FinetuneConfig, FinetuneError, Finetuner

        stage = self.state["stages"].setdefault("finetune_parts", {"parts": []})
        parts = stage["parts"]
        # fine-tuning's last evaluation may end up to one episode and its homing after its own
        # budget (agents/finetune/actor.py): that much is kept back, so the arm budget holds
        ft = FinetuneConfig.__dataclass_fields__
        margin = float(
            self.cfg.finetune.get("episode_duration", ft["episode_duration"].default)
        ) + float(self.cfg.finetune.get("homing_allowance", ft["homing_allowance"].default))
        minutes = (self.arm_s_left - self.cfg.acceptance_arm_s() - margin) / 60.0
        if minutes < MIN_FINETUNE_MINUTES:
            if not parts:
                return {"skipped": f"{minutes:.2f} arm min left before the acceptance (< {MIN_FINETUNE_MINUTES})",
                        "candidate": "candidate_sim.npz", "parts": []}  # fmt: skip
            return {"parts": parts, "candidate": parts[-1]["policy"]}
        chosen = self.state["stages"]["train"]["chosen"]["run"]
        which = "best" if not parts else str(Path(parts[-1]["out"]) / "final_model.zip")
        out = self.out / "finetune" / f"part-{len(parts) + 1}"
        placement = {
            "actor_cpus": self.cfg.client_cpus,
            "actor_rt_priority": self.cfg.client_rt_priority,
        }
        options = {"learning_rate": FINETUNE_LEARNING_RATE, **{k: v for k, v in placement.items() if v is not None},
                   **self.cfg.finetune}  # fmt: skip
        config = FinetuneConfig(source=chosen, backend=self.uri, minutes=minutes, out=str(out), seed=self.cfg.seed + len(parts),
                                which=which, evaluate=False, baselines=[], progress=self.cfg.progress, timeout=self.cfg.timeout,
                                **options)  # fmt: skip
        try:
            summary = Finetuner(config).run()
        except FinetuneError as exc:
            raise TuneError(f"fine-tuning: {exc}") from None
        self.state["arm_s"] = float(self.state["arm_s"]) + 60.0 * float(
            summary.get("arm_minutes", 0.0)
        )
        part = {"out": str(out), "policy": str(out / "policy.npz"), "arm_minutes": summary.get("arm_minutes"),
                "transitions": summary.get("transitions"), "gradient_steps": summary.get("gradient_steps"),
                "cuts": summary.get("cuts"), "fault": summary.get("fault"), "interrupted": summary.get("interrupted"),
                "kept": summary.get("kept"), "eval_curve": summary.get("eval_curve"),
                "deadline_misses": summary.get("deadline_misses")}  # fmt: skip
        parts.append(part)
        self._save()
        if summary.get("fault") or (summary.get("error") and not summary.get("interrupted")):
            raise TuneArmFault(f"fine-tuning ended with a fault/error of the arm side ({summary.get('fault') or summary.get('error')}); "
                            f"its model is saved in {out}: check the arm, then rerun to continue")  # fmt: skip
        if summary.get("interrupted"):
            raise TuneInterrupted
        return {"parts": parts, "candidate": part["policy"]}

    # --- 7. accept ------------------------------------------------------------------------------
    def candidate_path(self) -> Path:
        path = Path(self.state["stages"]["finetune"]["candidate"])
        return path if path.is_absolute() or path.exists() else self.out / path

    def _stage_accept(self) -> dict:
        from agents.controller import ResidualController
        from agents.policy_io import load_policy

        from .acceptance import acceptance_references, run_acceptance
        from .classical import classical_controller

        model = str(self.out / "model.yaml")
        classical = classical_controller(self.classical_choice(), model)
        candidates = {"policy": ResidualController(load_policy(self.candidate_path()))}
        if self.feedforward_path() is not None:
            from baselines import make_controller

            choice = self.classical_choice()
            candidates["feedforward"] = make_controller(choice["controller"], model=model, feedforward=self.feedforward_path(),
                                                        **choice.get("options", {}))  # fmt: skip
        references = acceptance_references(self.cfg.acceptance_count, self.cfg.reference)
        arm = self._open_arm()
        result: dict = {}
        try:
            result = run_acceptance(
                arm, candidates, classical, references, log=self._log if self.cfg.progress else None
            )
        finally:
            arm.close()
            self.state["arm_s"] = float(self.state["arm_s"]) + float(result.get("arm_s", 0.0))
        result["deployed"] = result["chosen"] if result["test"]["better"] else "classical"
        return result

    def feedforward_path(self) -> Path | None:
        """DIR/feedforward.npz when the feed-forward stage made one."""
        stage = self.state["stages"].get("feedforward", {})
        return self.out / stage["file"] if stage.get("file") else None

    # --- 8. outputs -------------------------------------------------------------------------
    def _stage_outputs(self) -> dict:
        from .report import write_outputs

        return write_outputs(self)


def _logged_seconds(data: Path) -> float:
    """Arm seconds in the identification's logs (one row per 1 ms sample)."""
    total = 0
    for path in Path(data).glob("*.csv"):
        with open(path) as fh:
            total += sum(1 for _ in fh) - 1
    return total * SAMPLE_PERIOD
