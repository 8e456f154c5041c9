#!/usr/bin/python3
"""Turns aemc-sim / aemc-plant traces and sweep summaries into PNG figures.

Uses Debian's python3-matplotlib (run with /usr/bin/python3).

  plot.py cil TRACE.csv OUTDIR        Fig. 4 (position, estimate, target), Fig. 5 (T_i)
  plot.py rotary TRACE.csv OUTDIR     Fig. 2 (angle estimation error vs delta-theta),
                                      Fig. 3 (discrete eigenvalues vs T_i)
  plot.py sweep SUMMARY.json OUT.png  tracking RMS per controller over a sweep
  plot.py loop PLANT_TRACE.csv OUTDIR  Fig. 4 / Fig. 5 of a real-time run (scripts/demo): the
                                      plant trace, its .publish.csv and OUTDIR/states.jsonl
"""
import csv
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        sys.exit(f"plot.py: {path}: no rows")
    cols = {k: [] for k in rows[0]}
    for r in rows:
        for k, v in r.items():
            try:
                cols[k].append(float(v))
            except ValueError:
                cols[k].append(float("nan"))
    return cols


def cil(trace, outdir):
    c = read(trace)
    t = c["t_s"]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(t, c["y_meas"], ".", ms=1.5, color="0.75", label="measured (noisy)")
    ax.plot(t, c["y_true"], color="tab:blue", label="plant position")
    est_t = [s for s, h in zip(c["est_stamp_s"], c["has_estimate"]) if h]
    est_p = [p for p, h in zip(c["est_position"], c["has_estimate"]) if h]
    ax.plot(est_t, est_p, color="tab:red", lw=1, label="estimate (at its stamp)")
    ax.plot(t, c["target"], color="tab:orange", label="target")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position [m]")
    ax.set_title("Fig. 4 analogue: cloud-in-the-loop, 0.83 s delay")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "fig4_position.png"), dpi=110)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(t, [1e3 * v for v in c["T_i_s"]], lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("T_i [ms]")
    ax.set_title("Fig. 5 analogue: sampling interval seen by the controller")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "fig5_Ti.png"), dpi=110)


def rotary(trace, outdir, dtheta=0.0524):
    c = read(trace)
    t = c["t_s"]
    fig, ax = plt.subplots(figsize=(9, 4))
    err = [e / dtheta for e in c["est_error"]]
    ax.plot(t, err, lw=0.6, label="angle estimation error / delta-theta")
    ax.axhline(1, color="k", ls="--", lw=0.8)
    ax.axhline(-1, color="k", ls="--", lw=0.8, label="one encoder step")
    ax.set_ylim(-1.5, 1.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error / delta-theta")
    ax.set_title("Fig. 2 analogue: rotary system, angle estimation error")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "fig2_angle_error.png"), dpi=110)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    Ti = [1e3 * v for v in c["T_i_s"]]
    ax[0].plot(Ti, c["eso_eig_re"], ".", ms=2, label="ESO")
    ax[0].plot(Ti, c["ctl_eig_re"], ".", ms=2, label="control")
    ax[0].set_xscale("log")
    ax[0].set_xlabel("T_i [ms]")
    ax[0].set_ylabel("discrete eigenvalue (real)")
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    ax[1].plot(t, c["eso_eig_re"], lw=0.6, label="ESO")
    ax[1].plot(t, c["ctl_eig_re"], lw=0.6, label="control")
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("discrete eigenvalue (real)")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    fig.suptitle("Fig. 3 analogue: discrete poles follow T_i (long intervals at standstill)")
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "fig3_eigenvalues.png"), dpi=110)


def sweep(summary, out):
    with open(summary) as f:
        rows = json.load(f)
    kind = rows[0]["sweep"]["kind"]
    by = {}
    for r in rows:
        by.setdefault(r["controller"], []).append(r)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, rs in by.items():
        x = [r["sweep"]["value"] * (1e3 if kind == "jitter" else 100) for r in rs]
        y = [r["tracking_rms"] if r["tracking_rms"] is not None else float("nan") for r in rs]
        m = ["o" if r["stable"] else "x" for r in rs]
        line, = ax.plot(x, y, label=name)
        for xi, yi, mi in zip(x, y, m):
            ax.plot(xi, yi, mi, color=line.get_color())
    ax.set_yscale("log")
    ax.set_xlabel("jitter [ms]" if kind == "jitter" else f"{kind} loss [%]")
    ax.set_ylabel("tracking RMS after settling [m]")
    ax.set_title(f"Controllers vs {kind}, 0.83 s delay (o: max error after settling < 5 m, x: not)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def realtime_loop(trace, outdir):
    c = read(trace)
    t = [v * 1e-6 for v in c["t_us"]]
    offset = c["clock_us"][0] - c["t_us"][0]  # plant clock - plant time since start
    est_t, est_p = [], []
    states = os.path.join(outdir, "states.jsonl")
    if os.path.exists(states):
        with open(states) as f:
            for line in f:
                s = json.loads(line)
                if s.get("x_hat") and s.get("plant_t_us"):  # 0: not initialised yet
                    est_t.append((s["plant_t_us"] - offset) * 1e-6)
                    est_p.append(s["x_hat"][0])
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(t, c["y"], ".", ms=1.5, color="0.75", label="measured (noisy)")
    ax.plot(t, c["position"], color="tab:blue", label="plant position")
    if est_t:
        ax.plot(est_t, est_p, color="tab:red", lw=1, label="server estimate (at its stamp)")
    ax.plot(t, c["target"], color="tab:orange", label="target")
    ax.set_xlabel("plant time [s]")
    ax.set_ylabel("position")
    ax.set_title("Fig. 4 analogue: aemc-server + aemc-plant over MQTT, real time")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "fig4_position.png"), dpi=110)
    stamps = []
    pub = trace + ".publish.csv"
    if os.path.exists(pub):
        with open(pub, newline="") as f:
            stamps = sorted({int(r["stamp_us"]) for r in csv.DictReader(f) if r["stamp_us"]})
    # The publish trace stamps on plant time since start (no clock offset) unless they are
    # clock values: shift only those.
    stamp_offset = offset if stamps and stamps[0] > offset // 2 > 0 else 0
    fig, ax = plt.subplots(figsize=(9, 3.5))
    if len(stamps) > 1:
        ax.plot([(s - stamp_offset) * 1e-6 for s in stamps[1:]],
                [(b - a) * 1e-3 for a, b in zip(stamps, stamps[1:])], lw=0.8)
    ax.set_xlabel("plant time [s]")
    ax.set_ylabel("T_i [ms]")
    ax.set_title("Fig. 5 analogue: intervals between the stamps the server received")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "fig5_Ti.png"), dpi=110)


if __name__ == "__main__":
    modes = {"cil": cil, "rotary": rotary, "sweep": sweep, "loop": realtime_loop}
    if len(sys.argv) != 4 or sys.argv[1] not in modes:
        sys.exit(__doc__)
    modes[sys.argv[1]](sys.argv[2], sys.argv[3])
