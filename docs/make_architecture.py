"""Draw docs/img/architecture.png: one sample's path, and fine-tuning's actor and learner.

    python docs/make_architecture.py            # writes docs/img/architecture.png

The boxes name the modules that do each step (read the code there to check a box):
``dahl_gym/runner.py`` (run_trial), ``dahl_gym/residual.py`` (ResidualControl),
``dahl_gym/arm.py`` (the Arm interface), ``dahl_gym/rig.py`` (the simulated rig),
``dahl_gym/hardware/{client,server,safety}.py`` and ``drivers/``, ``agents/finetune/``.
Only matplotlib is needed.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyBboxPatch

OUT = Path(__file__).resolve().parent / "img" / "architecture.png"

# colours by layer
LOOP, CONTROL, SIM, LINK, ARM_SIDE, LEARN, SHARED = (
    "#dbe9f6",  # the loop
    "#fde9c9",  # controllers and the residual component
    "#dff2dd",  # the simulated rig
    "#ece2f4",  # the client side of the link
    "#f9d9d9",  # the arm side: server, safety, driver
    "#fff4b3",  # the learner
    "#e8e8e8",  # shared memory
)


def box(ax, x, y, w, h, title, text="", color="white", title_size=10.5):
    """A rounded box: a bold title, smaller lines of ``text`` under it (a block, dedented;
    its first and last line breaks dropped), in axes units, origin bottom left."""
    ax.add_patch(
        FancyBboxPatch(
            (x, y), w, h, boxstyle="round,pad=0.006,rounding_size=0.012",
            facecolor=color, edgecolor="#444444", linewidth=1.0,
        )
    )  # fmt: skip
    top = (
        x + w / 2,
        y + h,
    )  # title and lines a fixed number of points below the top edge
    ax.annotate(title, top, xytext=(0, -6), textcoords="offset points", ha="center", va="top",
                fontsize=title_size, weight="bold")  # fmt: skip
    text = textwrap.dedent(text).strip("\n")
    if text:
        ax.annotate(text, top, xytext=(0, -24), textcoords="offset points", ha="center", va="top",
                    fontsize=8.6, linespacing=1.3)  # fmt: skip


def arrow(ax, start, end, label="", color="#333333", offset=(0.0, 0.0), style="-|>", rad=0.0,
          ha="center", beside=None):  # fmt: skip
    """An arrow from ``start`` to ``end``, its label centred at the middle moved by ``offset``;
    ``beside=gap``: the label starts ``gap`` to the right of the middle (a vertical arrow's)."""
    if beside is not None:
        offset, ha = (beside, 0.0), "left"
    ax.annotate(
        "", xy=end, xytext=start,
        arrowprops={"arrowstyle": style, "color": color, "lw": 1.4, "shrinkA": 0, "shrinkB": 0,
                    "connectionstyle": f"arc3,rad={rad}"},
    )  # fmt: skip
    if label:
        mx, my = (
            (start[0] + end[0]) / 2 + offset[0],
            (start[1] + end[1]) / 2 + offset[1],
        )
        ax.text(mx, my, label, ha=ha, va="center", fontsize=8.4, color=color, style="italic")


def sample_path(ax) -> None:
    ax.text(
        0.5,
        0.985,
        "One sample k (1 ms) of run_trial",
        ha="center",
        va="top",
        fontsize=13,
        weight="bold",
    )

    # the loop
    box(ax, 0.03, 0.83, 0.94, 0.11, "run_trial  (dahl_gym/runner.py: the one closed loop)", """
        per sample k:  m = arm.current (sample index, measured q, qdot; the truth on a simulated arm)
        tau = controller.step(w_d[k], wdot_d[k], m.q, m.qdot)     arm.apply(tau)     k -> k + 1
        the Trial: time-first histories, L2_T on the true velocity where the arm knows it
    """, LOOP)  # fmt: skip

    # the controller
    box(ax, 0.03, 0.50, 0.44, 0.25, "controller", """
        a baseline (baselines/: id-static, id-dahl,
        pd-static, pd-dahl): torque from gains and model

        or a residual controller: agents.ResidualController
        (an exported policy.npz) or pd-dahl+dob, built on
    """, CONTROL)  # fmt: skip
    box(ax, 0.06, 0.515, 0.38, 0.105, "ResidualControl  (dahl_gym/residual.py)", """
        update: baseline torque, observer d_hat (torque the model misses)
        every 10 samples: hold(policy(obs))  =  clip x bound x gate
        command = baseline + held residual
    """, "#fff8ec", title_size=9.5)  # fmt: skip

    # the interface
    box(ax, 0.53, 0.62, 0.44, 0.13, "Arm  (dahl_gym/arm.py: the sample interface)", """
        reset(q0, seed, periods) -> Measurement
        apply(torque (n, 2) Nm): held one period, then the next sample
        open_arm(spec): a scenario -> Rig;  'udp://HOST:PORT' -> UdpArm
    """, LOOP)  # fmt: skip

    arrow(ax, (0.25, 0.83), (0.25, 0.75), "w_d, wdot_d, measured q, qdot", beside=0.01)
    arrow(ax, (0.47, 0.685), (0.53, 0.685), "tau (n, 2) Nm", offset=(0.0, 0.018))
    arrow(ax, (0.75, 0.75), (0.75, 0.83), "Measurement k + 1", beside=0.01)

    # simulated rig
    box(ax, 0.03, 0.05, 0.30, 0.40, "simulated rig", """
        dahl_gym/rig.py  (Rig: n rows of a scenario)
    """, SIM)  # fmt: skip
    steps = [
        ("actuation", "saturation, DAC, one-sample delay"),
        ("ArmPlant", "RK4 at 1 ms, Dahl / LuGre friction"),
        ("sensing", "encoder counts, velocity estimate"),
    ]
    for i, (title, line) in enumerate(steps):
        y = 0.31 - i * 0.095
        box(ax, 0.05, y, 0.26, 0.075, title, line, "#f3fbf2", title_size=9.5)
        if i:
            arrow(ax, (0.18, y + 0.095), (0.18, y + 0.075))

    # the link and the arm side
    box(ax, 0.37, 0.05, 0.60, 0.40, "the arm behind a UDP link", color=LINK)
    box(ax, 0.39, 0.30, 0.22, 0.095, "UdpArm", "hardware/client.py\nCOMMAND k, waits for sample k+1", "#f7f1fb",
        title_size=9.5)  # fmt: skip
    box(ax, 0.66, 0.30, 0.29, 0.095, "ArmServer  (dahl-gym serve)", """
        hardware/server.py: owns the 1 ms clock
        decode, session rules; realtime | lockstep
    """, ARM_SIDE, title_size=9.5)  # fmt: skip
    box(ax, 0.66, 0.175, 0.29, 0.095, "SafetySupervisor", """
        hardware/safety.py: clip, velocity and joint trips,
        watchdog (held torque, then zero), latched faults
    """, ARM_SIDE, title_size=9.5)  # fmt: skip
    box(ax, 0.66, 0.065, 0.29, 0.08, "Driver  (hardware/drivers/)", """
        emulator (a Rig) | mit-can | moteus | yours
    """, ARM_SIDE, title_size=9.5)  # fmt: skip
    box(ax, 0.39, 0.075, 0.22, 0.18, "every exit path", """
        zero torque, driver disabled
        (signals, exceptions, faults)

        a miss: the arm side holds the
        torque (flag MEAS_HELD); run_trial
        tells the observer (held_period)
    """, "#fbeeee", title_size=9.5)  # fmt: skip

    arrow(ax, (0.61, 0.36), (0.66, 0.36), "UDP", offset=(0.0, 0.016))
    arrow(ax, (0.66, 0.33), (0.61, 0.33), "", color="#7a4a9a")
    arrow(ax, (0.79, 0.30), (0.79, 0.27), "command", beside=0.012)
    arrow(ax, (0.79, 0.175), (0.79, 0.145), "write(torque)", beside=0.012)
    arrow(ax, (0.958, 0.105), (0.958, 0.33), color="#7a4a9a")
    ax.text(0.963, 0.21, "read(), checked", rotation=90, ha="left", va="center", fontsize=8.0, color="#7a4a9a",
            style="italic")  # fmt: skip
    ax.text(
        0.635,
        0.305,
        "MEASUREMENT",
        ha="center",
        va="top",
        fontsize=7.6,
        color="#7a4a9a",
        style="italic",
    )

    # Arm -> the two implementations
    # Arm -> its two implementations, by a line under the controller box
    ax.plot([0.62, 0.62, 0.18], [0.62, 0.475, 0.475], color="#333333", lw=1.4)
    arrow(ax, (0.18, 0.475), (0.18, 0.45))
    arrow(ax, (0.62, 0.475), (0.62, 0.45))
    ax.text(0.19, 0.462, "Rig", ha="left", va="center", fontsize=8.4, style="italic")
    ax.text(0.63, 0.462, "UdpArm", ha="left", va="center", fontsize=8.4, style="italic")


def finetune(ax) -> None:
    ax.text(0.5, 0.97, "Fine-tuning on the arm: two processes that never wait for each other (agents/finetune/)",
            ha="center", va="top", fontsize=13, weight="bold")  # fmt: skip
    box(ax, 0.03, 0.18, 0.36, 0.68, "actor  (actor.py, numpy only)", """
        the 1 kHz loop, pinned, SCHED_FIFO

        per sample: ResidualController with the
        policy's current weights (LivePolicy),
        SAC's exploration in training episodes

        episodes: training (held-out family references),
        evaluation every 90 s (validation reference),
        homing between them (hardware/homing.py)

        new weights taken at an action boundary

        safety envelope: an episode is cut, the arm homed
    """, LOOP)  # fmt: skip
    box(ax, 0.43, 0.30, 0.18, 0.56, "shared memory", """
        (shared.py)

        transitions: obs, action,
        reward, next obs, flags

        weights (sequence lock)
        best weights

        counters: misses booked as
        learning | quiet
    """, SHARED)  # fmt: skip
    box(ax, 0.65, 0.18, 0.32, 0.68, "learner  (learner.py, SB3)", """
        SAC / TQC loaded from the run:
        actor, critics, entropy coefficient
        one torch thread, niced, the other CPU

        drain transitions -> replay buffer
        utd gradient steps per transition
        publish weights after each chunk

        quiet windows (asleep): misses without
        the learner, measured in the same run
        checkpoints, TensorBoard, summary.json
    """, LEARN)  # fmt: skip
    arrow(ax, (0.39, 0.62), (0.43, 0.62), "write a row", offset=(0.0, 0.035))
    arrow(ax, (0.61, 0.62), (0.65, 0.62), "read rows", offset=(0.0, 0.035))
    arrow(ax, (0.65, 0.45), (0.61, 0.45), "new weights", offset=(0.0, 0.035))
    arrow(ax, (0.43, 0.45), (0.39, 0.45))
    ax.text(0.21, 0.13, "-> UdpArm -> dahl-gym serve (above): the arm side's safety unchanged",
            ha="center", fontsize=8.6, style="italic")  # fmt: skip
    ax.text(0.52, 0.20, "real time: no waiting\nlockstep: barriers,\nbit-for-bit reproducible",
            ha="center", va="center", fontsize=8.6, style="italic")  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help=f"the PNG (default {OUT})")
    args = parser.parse_args(argv)
    fig = plt.figure(figsize=(12, 14))
    top = fig.add_axes([0.0, 0.33, 1.0, 0.67])
    bottom = fig.add_axes([0.0, 0.0, 1.0, 0.31])
    for ax in (top, bottom):
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.axis("off")
    sample_path(top)
    finetune(bottom)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
