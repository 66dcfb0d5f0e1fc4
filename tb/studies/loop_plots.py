"""Figures of a tuned loop (``swarmpid tune --plot DIR``): step responses, Bode and Nyquist.

One PNG per tune, four panels for each code triple shown (the tune's result, and the exhaustive
optimum or the scored codes beside it):

1. the chip's own step experiment (replica: rails, circuit, sensors), ``v_meas`` and the
   reference over the window;
2. the small-signal step response of the linearised loop (:mod:`tb.studies.linear_check`),
   normalised, over the check's horizon, with the window's end and the +-2 % band;
3. Bode magnitude and phase of the loop ``L = C G`` (exact dead time), crossover marked;
4. Nyquist plot of ``L`` near -1, with the circle of radius ``1/Ms`` that it touches.
"""

import os

import numpy as np

from tb.io.atomic import atomic_path
from tb.studies.linear_check import SETTLING, loop_systems

__all__ = ["write_loop_figure"]


def _loop_response(evaluator, codes):
    """``w``, ``L(jw)`` (exact), ``t``, small-signal step ``y`` of ``codes``."""
    import control
    sy = loop_systems(evaluator, codes)
    lp, (kp, ki, kd, tau) = sy["plant"], sy["gains"]
    fast, slow = lp.time_scales()
    w = np.logspace(np.log10(1e-2 / slow), np.log10(1e2 / min(fast, tau)), 2000)
    s = 1j * w
    c = kp + (ki / s if ki > 0 else 0) + (kd * s / (tau * s + 1) if kd > 0 else 0)
    window = evaluator.window_ticks * evaluator.tick_seconds
    t = np.linspace(0, 10 * window, 4000)
    y = np.asarray(control.step_response(sy["T"], T=t).outputs).reshape(-1)
    return w, c * lp.freq(w), t, y, window


def write_loop_figure(evaluator, entries, path, title):
    """Write the four-panel figure of ``entries`` (a list of ``(label, codes)``) to ``path``
    (PNG, atomically); returns ``path``.

    Raises
    ------
    OSError
        When ``path`` cannot be written (the message names it).
    """
    # matplotlib takes ~1 s to import and only the plots need it
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    phase_ax = ax[1, 0].twinx()
    ch = evaluator.channel
    for label, codes in entries:
        codes = tuple(int(c) for c in codes)
        name = f"{label} {codes}"
        res = evaluator.step_response(np.array([codes]))
        ax[0, 0].plot(res.t, res.v_meas[0], label=name)
        w, loop, t, y, window = _loop_response(evaluator, codes)
        grows = bool(np.max(np.abs(y)) > 3)
        ax[0, 1].plot(t, y, label=name + (": grows without bound (unstable)" if grows else ""))
        if grows:
            ax[0, 1].set_ylim(-0.5, 2.5)
        line, = ax[1, 0].semilogx(w, 20 * np.log10(np.abs(loop)), label=name)
        phase_ax.semilogx(w, np.degrees(np.unwrap(np.angle(loop))), ls=":",
                          color=line.get_color())
        ms = np.max(1 / np.abs(1 + loop))
        ax[1, 1].plot(loop.real, loop.imag, color=line.get_color(),
                      label=f"{name}: Ms {ms:.2f}")
        circle = np.exp(1j * np.linspace(0, 2 * np.pi, 200)) / ms - 1
        ax[1, 1].plot(circle.real, circle.imag, ls="--", lw=0.8, color=line.get_color())
    ax[0, 0].plot(res.t, res.v_ref, "k:", lw=1, label="reference")
    ax[0, 0].set(title="the chip's step experiment (rails, circuit)", xlabel="t (s)",
                 ylabel="v_meas (V)")
    ax[0, 1].axvline(window, color="grey", lw=0.8)
    ax[0, 1].axhspan(1 - SETTLING, 1 + SETTLING, color="grey", alpha=0.2)
    ax[0, 1].set(title="small-signal step (linear, no rails); | = window end",
                 xlabel="t (s)", ylabel="y / step")
    ax[1, 0].axhline(0, color="grey", lw=0.8)
    phase_ax.axhline(-180, color="grey", lw=0.8, ls=":")
    phase_ax.set_ylabel("phase (deg, dotted)")
    ax[1, 0].set(title="Bode of the loop L = C G (exact dead time)", xlabel="w (rad/s)",
                 ylabel="|L| (dB, solid)")
    ax[1, 1].plot([-1], [0], "kx")
    ax[1, 1].set(title="Nyquist of L near -1 (dashed: distance 1/Ms)", xlim=(-3, 1),
                 ylim=(-2.5, 1.5), xlabel="Re", ylabel="Im")
    ax[1, 1].set_aspect("equal")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"{title}: {ch.name}")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return path
