"""PNG figures of a run: Figs. 3-6 of the paper, plus thrust and tilt. Imports matplotlib
only here (the numerical core never does)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

AXES = ("x", "y", "z")
ATT = ("theta", "psi", "phi")


def write_plots(record, out_dir: str | Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = record.t_s
    labels = record.labels
    paths = []

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    # Fig. 3: trajectories, with the formation drawn at a few instants.
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*record.leader_p_m.T, "k-", lw=1.5, label="leader 0")
    for i, l in enumerate(labels):
        ax.plot(*record.p_m[:, i].T, lw=1, label=f"follower {l}")
    for frac in (0.0, 0.25, 0.5, 1.0):
        k = min(int(frac * (len(t) - 1)), len(t) - 1)
        pts = np.vstack([record.leader_p_m[k], record.p_m[k]])
        ring = np.vstack([pts[1:], pts[1:2]])
        ax.plot(*ring.T, "--", color="grey", lw=0.8)
        ax.scatter(*pts.T, s=12, color="k")
    ax.set_xlabel("x (East), m")
    ax.set_ylabel("y (North), m")
    ax.set_zlabel("z (Up), m")
    ax.set_title("Fig. 3: trajectories (formation at t = 0, T/4, T/2, T)")
    ax.legend(fontsize=8)
    save(fig, "fig3_trajectories.png")

    def grid(series, names, title, unit, fname):
        fig, axs = plt.subplots(len(names), 1, figsize=(7, 2.2 * len(names)), sharex=True)
        for a, name in enumerate(names):
            for i, l in enumerate(labels):
                axs[a].plot(t, series[:, i, a], lw=1, label=f"{l}")
            axs[a].set_ylabel(f"{name}, {unit}")
            axs[a].grid(alpha=0.3)
        axs[0].legend(title="follower", fontsize=8, ncol=len(labels))
        axs[0].set_title(title)
        axs[-1].set_xlabel("t, s")
        save(fig, fname)

    grid(record.observer_error_m, [f"{c}0 - {c}^" for c in AXES], "Fig. 4: observer errors", "m", "fig4_observer_errors.png")
    grid(record.formation_error_m, [f"e_{c}" for c in AXES], "Fig. 5: formation position errors", "m",
         "fig5_position_errors.png")
    grid(record.attitude_error_rad, [f"e_{c}" for c in ATT], "Fig. 6: attitude errors", "rad", "fig6_attitude_errors.png")

    tilt = np.degrees(np.arccos(np.clip(np.cos(record.att_rad[..., 0]) * np.cos(record.att_rad[..., 2]), -1, 1)))
    fig, axs = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    for i, l in enumerate(labels):
        axs[0].plot(t, record.thrust_n[:, i], lw=1, label=f"{l}")
        axs[1].plot(t, tilt[:, i], lw=1)
    axs[0].set_ylabel("thrust, N")
    axs[1].set_ylabel("tilt, deg")
    axs[1].set_xlabel("t, s")
    axs[0].legend(title="follower", fontsize=8, ncol=len(labels))
    axs[0].set_title(f"Thrust and tilt ({record.scenario.profile_name} profile)")
    for a in axs:
        a.grid(alpha=0.3)
    save(fig, "thrust_tilt.png")
    return paths


def write_campaign_plot(rows: list[dict], conditions, path) -> Path | None:
    """The campaign's figure: the largest formation error after settling against the estimate
    loss rate and against the network delay, from the conditions that vary only those (and a
    bar per condition when there are none); None if no row has a figure to plot."""
    from bridge.scenario.overrides import parse_channel_spec

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_name = {r["condition"]: r for r in rows}
    loss, delay = [], []
    for c in conditions:
        r = by_name.get(c.name, {})
        err = r.get("steady_max_m")
        if err is None or set(c.overrides) - {"net"} or "net" not in c.overrides:
            continue
        spec = parse_channel_spec(c.overrides["net"])
        if set(spec) - {"seed"} <= {"loss", "burst"} and "loss" in spec:
            loss.append((spec["loss"], err, spec.get("burst", 0.0) > 1.0))
        elif set(spec) - {"seed"} <= {"delay_ms", "jitter_ms"} and "delay_ms" in spec:
            delay.append((spec["delay_ms"], err))
    path = Path(path)
    if loss or delay:
        panels = [p for p, pts in (("loss", loss), ("delay", delay)) if pts]
        fig, axs = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.5), squeeze=False)
        axes = dict(zip(panels, axs[0]))
        if loss:
            for bursty, marker, name in ((False, "o", "independent"), (True, "s", "bursty")):
                pts = sorted((x, y) for x, y, b in loss if b == bursty)
                if pts:
                    axes["loss"].semilogy(*zip(*pts), marker=marker, label=name)
            axes["loss"].set_xlabel("estimate loss rate")
            axes["loss"].legend(fontsize=8)
        if delay:
            axes["delay"].semilogy(*zip(*sorted(delay)), marker="o")
            axes["delay"].set_xlabel("network delay, ms")
        for a in axes.values():
            a.set_ylabel("largest error after settling, m")
            a.grid(alpha=0.3, which="both")
    else:
        named = [(r["condition"], r["steady_max_m"]) for r in rows if r.get("steady_max_m") is not None]
        if not named:
            return None
        fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(named)), 3.5))
        ax.bar([n for n, _ in named], [v for _, v in named])
        ax.set_yscale("log")
        ax.set_ylabel("largest error after settling, m")
        ax.tick_params(axis="x", rotation=60)
    fig.suptitle("Formation error under the campaign's conditions")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


MAX_BINS = 50


def _step_bins(values: np.ndarray) -> np.ndarray | int:
    """Histogram edges for times on the outer steps' grid: a whole number of steps wide (the
    step: the smallest gap between two values), centred on the steps, so that no bin holds one
    step more than its neighbour by aliasing."""
    distinct = np.unique(values)
    if distinct.size < 2:
        return 1
    step = float(np.min(np.diff(distinct)))
    width = step * max(1, int(np.ceil((distinct[-1] - distinct[0]) / step / MAX_BINS)))
    return np.arange(distinct[0] - step / 2, distinct[-1] + width, width)


def write_montecarlo_plots(rows: list[dict], out_dir: str | Path, title: str) -> list[Path]:
    """A Monte Carlo study's figures (bridge/runs/montecarlo.py): the histogram and the empirical
    CDF of the observer and formation settling times over the runs that settled (the share that
    never did in each panel's legend). montecarlo_histogram.png, montecarlo_cdf.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done = [r for r in rows if not r.get("error")]
    series = [(name, np.array([r[key] for r in done], dtype=float))
              for name, key in (("observer", "observer_settling_s"), ("formation", "formation_settling_s"))]
    paths = []
    for kind in ("histogram", "cdf"):
        fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
        for ax, (name, values) in zip(axs, series):
            finite = np.sort(values[np.isfinite(values)])
            never = values.size - finite.size
            label = f"{finite.size} settled, {never} never"
            if kind == "histogram":
                ax.hist(finite, bins=_step_bins(finite), label=label)
                ax.set_ylabel("runs")
            else:  # a run that never settles keeps the CDF below 1
                ax.step(finite, np.arange(1, finite.size + 1) / max(values.size, 1), where="post", label=label)
                ax.set_ylim(0.0, 1.02)
                ax.set_ylabel("share of runs settled")
            ax.set_xlabel(f"{name} settling time, s")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        fig.suptitle(f"{title}: {'histogram' if kind == 'histogram' else 'CDF'} of the settling times")
        fig.tight_layout()
        path = out / f"montecarlo_{kind}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
