"""Figures of the paper's comparison (matplotlib, imported only here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


_MARGINS = dict(left=0.12, right=0.97, bottom=0.1, top=0.9, hspace=0.35)


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - matplotlib is a core dependency
        raise ImportError("figures need matplotlib: pip install matplotlib") from exc
    return plt


def desired_velocity_figure(t, w_d, path: Path) -> None:
    """Fig. 5: w_d1 and w_d2 against time. t: (T,) s, w_d: (T, 2) rad/s."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 4.5))
    for j, ax in enumerate(axes):
        ax.plot(t, w_d[:, j])
        ax.set_ylabel(f"$\\omega_{{d{j + 1}}}$ (rad/s)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Desired velocity (paper Fig. 5)")
    fig.subplots_adjust(**_MARGINS)  # fixed margins: tight_layout costs ~0.1 s a figure
    fig.savefig(path, dpi=120)
    plt.close(fig)


def velocity_error_figure(t, velocity_error, title: str, path: Path) -> None:
    """Figs. 6-9: velocity error per joint in deg/s. velocity_error: (T, 2) rad/s."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 4.5))
    for j, ax in enumerate(axes):
        ax.plot(t, np.degrees(velocity_error[:, j]), lw=0.8)
        ax.set_ylabel(f"$\\tilde\\omega_{j + 1}$ (deg/s)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.subplots_adjust(**_MARGINS)  # fixed margins: tight_layout costs ~0.1 s a figure
    fig.savefig(path, dpi=120)
    plt.close(fig)


def l2t_bar_figure(names, values, path: Path, errors=None, title: str = "$L_2^T$ norm (paper Fig. 10)") -> None:
    """Fig. 10: bar chart of L2_T (rad/s) per controller, optional error bars."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(names, values, yerr=errors, capsize=4 if errors is not None else 0, color="tab:blue")
    ax.set_ylabel("$L_2^T[\\tilde\\omega]$ (rad/s)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    fig.subplots_adjust(**_MARGINS)  # fixed margins: tight_layout costs ~0.1 s a figure
    fig.savefig(path, dpi=120)
    plt.close(fig)


def torque_ramp_figure(t, velocities: dict[str, np.ndarray], torque, path: Path, breakaway: float | None = None) -> None:
    """Fig. 1: velocity response of one joint to tau = 0.5 t under each friction model.

    t: (T,) s; velocities: {label: (T,) rad/s}; torque: (T,) Nm. A second panel zooms
    on the breakaway (around ``breakaway`` s), where the models differ.
    """
    plt = _pyplot()
    fig, (ax_v, ax_z, ax_t) = plt.subplots(3, 1, figsize=(7, 6), gridspec_kw={"height_ratios": [3, 2, 1]})
    if breakaway is None:
        breakaway = float(t[np.argmax(np.abs(next(iter(velocities.values()))) > 0.05)])
    window = (t > breakaway - 0.4) & (t < breakaway + 0.15)
    for label, v in velocities.items():
        ax_v.plot(t, v, label=label)
        ax_z.plot(t[window], 1e3 * v[window], label=label)
    ax_v.set_ylabel("velocity (rad/s)")
    ax_v.legend()
    ax_z.set_ylabel("velocity (mrad/s)")
    ax_z.set_title("zoom on breakaway: presliding creep under Dahl", fontsize=9)
    ax_t.plot(t, torque, color="k")
    ax_t.set_ylabel("torque (Nm)")
    ax_t.set_xlabel("t (s)")
    for ax in (ax_v, ax_z, ax_t):
        ax.grid(alpha=0.3)
    fig.suptitle("Torque ramp $\\tau = 0.5t$ on the elbow joint (paper Fig. 1)")
    fig.subplots_adjust(**_MARGINS)  # fixed margins: tight_layout costs ~0.1 s a figure
    fig.savefig(path, dpi=120)
    plt.close(fig)
