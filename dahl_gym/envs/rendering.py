"""Drawing the arm and its velocity-error trace (matplotlib, imported only here, lazily).

The arm is drawn with the CICESE Pelican geometry behind the paper's coefficients
(docs/physics.md): links l1 = l2 = 0.26 m, q = 0 hanging straight down.
"""

from __future__ import annotations

import numpy as np

from ..extras import needs

LINK_1 = 0.26  # m, Pelican link 1
LINK_2 = 0.26  # m, Pelican link 2


def _matplotlib():
    with needs("rendering needs matplotlib", hint="pip install matplotlib (a dahl-gym dependency)"):
        import matplotlib
    return matplotlib


def arm_points(q) -> np.ndarray:
    """Base, elbow and tip positions (3, 2) in m for joint angles q (2,) rad (q = 0: hanging down)."""
    q1, q2 = float(q[0]), float(q[1])
    elbow = np.array([LINK_1 * np.sin(q1), -LINK_1 * np.cos(q1)])
    tip = elbow + np.array([LINK_2 * np.sin(q1 + q2), -LINK_2 * np.cos(q1 + q2)])
    return np.stack([np.zeros(2), elbow, tip])


class ArmRenderer:
    """Renders frames for ``render_mode`` ``"rgb_array"`` (Agg canvas, no pyplot) or ``"human"`` (a window)."""

    def __init__(self, render_mode: str, fps: int, duration: float) -> None:
        if render_mode not in ("rgb_array", "human"):
            raise ValueError(f"render_mode must be 'rgb_array' or 'human', got {render_mode!r}")
        self.render_mode = render_mode
        self.fps = fps
        self.duration = duration
        self._figure = None

    def _build(self):
        mpl = _matplotlib()
        if self.render_mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(8, 4), dpi=80)
            FigureCanvasAgg(fig)
        else:
            import matplotlib.pyplot as plt

            plt.ion()
            fig = plt.figure(figsize=(8, 4), dpi=80)
            self._interactive = mpl.get_backend().lower() not in (
                "agg",
                "pdf",
                "ps",
                "svg",
                "cairo",
                "template",
            )
            if self._interactive:
                plt.show(block=False)
        arm_ax = fig.add_axes((0.03, 0.08, 0.36, 0.84))
        reach = 1.1 * (LINK_1 + LINK_2)
        arm_ax.set_xlim(-reach, reach)
        arm_ax.set_ylim(-reach, reach)
        arm_ax.set_aspect("equal")
        arm_ax.set_xticks([])
        arm_ax.set_yticks([])
        (self._links,) = arm_ax.plot([], [], "-o", lw=6, color="tab:blue", mfc="k", ms=8)
        self._time_text = arm_ax.text(0.03, 0.95, "", transform=arm_ax.transAxes, va="top")
        err_ax = fig.add_axes((0.5, 0.14, 0.47, 0.78))
        err_ax.set_xlim(0.0, self.duration)
        err_ax.set_xlabel("t (s)")
        err_ax.set_ylabel("velocity error (deg/s)")
        err_ax.grid(True, alpha=0.3)
        (self._err1,) = err_ax.plot([], [], lw=1, label="joint 1")
        (self._err2,) = err_ax.plot([], [], lw=1, label="joint 2")
        err_ax.legend(loc="upper right")
        self._err_ax = err_ax
        self._figure = fig

    def render(self, q, velocity_error: np.ndarray, dt: float):
        """Draw the arm at q (2,) rad and the error history (k + 1, 2) rad/s; an (H, W, 3) uint8 frame or None."""
        if self._figure is None:
            self._build()
        points = arm_points(q)
        self._links.set_data(points[:, 0], points[:, 1])
        t = np.arange(len(velocity_error)) * dt
        err = np.degrees(velocity_error)
        self._err1.set_data(t, err[:, 0])
        self._err2.set_data(t, err[:, 1])
        peak = float(np.max(np.abs(err))) if err.size else 0.0
        self._err_ax.set_ylim(-1.1 * peak - 1e-3, 1.1 * peak + 1e-3)
        self._time_text.set_text(f"t = {t[-1] if len(t) else 0.0:.2f} s")
        canvas = self._figure.canvas
        if self.render_mode == "rgb_array":
            canvas.draw()
            return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
        canvas.draw_idle()
        if self._interactive:
            canvas.flush_events()
            canvas.start_event_loop(1.0 / self.fps)
        else:
            canvas.draw()
        return None

    def close(self) -> None:
        if self._figure is not None and self.render_mode == "human":
            import matplotlib.pyplot as plt

            plt.close(self._figure)
        self._figure = None
