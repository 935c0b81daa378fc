"""Figures of the paper's comparison (matplotlib, imported only here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .extras import needs

_MARGINS = dict(left=0.12, right=0.97, bottom=0.1, top=0.9, hspace=0.35)

#: One colour per controller in every figure (fig10_*, errors_*, reproduce's Figs. 6-10).
CONTROLLER_COLORS = {
    "id-static": "#1f77b4",  # blue
    "id-dahl": "#bcbd22",  # olive
    "pd-static": "#9467bd",  # purple
    "pd-dahl": "#d62728",  # red
    "pd-dahl+dob": "#2ca02c",  # green: the classical reference
    "pd-static+dob": "#98df8a",
    "id-dahl+dob": "#8c564b",
    "id-static+dob": "#c49c94",
}
#: Learned policies (any other label), in order of first appearance.
POLICY_COLORS = ("#ff7f0e", "#e377c2", "#7f7f7f", "#17becf", "#000000", "#ffbb78", "#f7b6d2")
LOG_RATIO = (
    20.0  # bar charts switch to a log axis when the largest bar is this many times the smallest
)


def controller_colors(labels) -> dict[str, str]:
    """``{label: colour}``: the fixed colour of a controller (:data:`CONTROLLER_COLORS`),
    the policies' in order of first appearance. Build it once from every label of a result
    so that a policy keeps its colour across that result's figures."""
    out: dict[str, str] = {}
    k = 0
    for label in labels:
        if label in out:
            continue
        if label in CONTROLLER_COLORS:
            out[label] = CONTROLLER_COLORS[label]
        else:
            out[label], k = POLICY_COLORS[k % len(POLICY_COLORS)], k + 1
    return out


def bars(ax, names, values, errors=None, colors=None) -> bool:
    """Bars with their values written on them; a log axis when one bar is :data:`LOG_RATIO`
    times another (True then)."""
    values = np.asarray(values, dtype=float)
    x = np.arange(len(names))
    ax.bar(x, values, color=[(colors or {}).get(n, "tab:blue") for n in names])
    errors = np.zeros_like(values) if errors is None else np.asarray(errors, dtype=float)
    spread = (
        np.isfinite(errors) & (errors > 0) & np.isfinite(values)
    )  # no cap where there is no spread
    if spread.any():
        ax.errorbar(
            x[spread],
            values[spread],
            yerr=errors[spread],
            fmt="none",
            ecolor="black",
            elinewidth=1.2,
            capsize=4,
        )
    tops = np.where(spread, values + np.where(spread, errors, 0.0), values)  # where each label sits
    positive = values[np.isfinite(values) & (values > 0)]
    log = positive.size > 1 and positive.max() / positive.min() >= LOG_RATIO
    finite_tops = tops[np.isfinite(tops)]
    if log:
        ax.set_yscale("log")
        ax.set_ylim(positive.min() / 2.5, finite_tops.max() * 4)
    else:
        ax.set_ylim(0, (finite_tops.max() if finite_tops.size else 1.0) * 1.18)
    for xi, top, v in zip(x, tops, values):  # above the bar, or above its error bar
        ax.annotate(f"{v:#.4g}", (xi, top if np.isfinite(top) else 0.0), xytext=(0, 2), textcoords="offset points",
                    ha="center", va="bottom", fontsize=7)  # fmt: skip
    ax.set_xticks(
        x,
        names,
        rotation=25 if len(names) > 4 or max(map(len, names), default=0) > 10 else 0,
        ha="right" if len(names) > 4 else "center",
    )
    ax.grid(axis="y", alpha=0.3, which="both" if log else "major")
    return log


def _pyplot():
    with needs("figures need matplotlib", hint="pip install matplotlib (a dahl-gym dependency)"):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    return plt


def save_figure(fig, out, dpi: int = 120) -> Path:
    """Lay ``fig`` out, write it to ``out`` (its folder made if missing), close it; the path."""
    out = Path(out)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    _pyplot().close(fig)
    return out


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


def velocity_error_figure(
    t, velocity_error, title: str, path: Path, color: str | None = None
) -> None:
    """Figs. 6-9: velocity error per joint in deg/s. velocity_error: (T, 2) rad/s."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 4.5))
    for j, ax in enumerate(axes):
        ax.plot(t, np.degrees(velocity_error[:, j]), lw=0.8, color=color)
        ax.set_ylabel(f"$\\tilde\\omega_{j + 1}$ (deg/s)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.subplots_adjust(**_MARGINS)  # fixed margins: tight_layout costs ~0.1 s a figure
    fig.savefig(path, dpi=120)
    plt.close(fig)


def l2t_bar_figure(
    names, values, path: Path, errors=None, title: str = "$L_2^T$ norm (paper Fig. 10)", colors=None
) -> None:
    """Fig. 10: bar chart of L2_T (rad/s) per controller, optional error bars, the values on
    the bars (a log axis when one is 20x another); colours: :func:`controller_colors`."""
    plt = _pyplot()
    names = list(names)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(names) + 2), 3.8))
    log = bars(ax, names, values, errors, colors or controller_colors(names))
    ax.set_ylabel("$L_2^T[\\tilde\\omega]$ (rad/s)" + (", log scale" if log else ""))
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def torque_ramp_figure(
    t, velocities: dict[str, np.ndarray], torque, path: Path, breakaway: float | None = None
) -> None:
    """Fig. 1: velocity response of one joint to tau = 0.5 t under each friction model.

    t: (T,) s; velocities: {label: (T,) rad/s}; torque: (T,) Nm. A second panel zooms
    on the breakaway (around ``breakaway`` s), where the models differ.
    """
    plt = _pyplot()
    fig, (ax_v, ax_z, ax_t) = plt.subplots(
        3, 1, figsize=(7, 6), gridspec_kw={"height_ratios": [3, 2, 1]}
    )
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
