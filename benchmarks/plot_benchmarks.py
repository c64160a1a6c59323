"""Plot the throughput benchmarks: vehicle-steps per second against batch size.

Reads benchmarks/results/bench_simulate.json (float32) and, if present,
bench_simulate_f64.json (``python -m benchmarks.bench_simulate --x64``),
and writes benchmarks/results/bench_simulate.png: one device, sharded over
all host devices, and the vmap baseline, for each dtype. If
bench_gradients.json is there too (``python -m benchmarks.bench_gradients``),
it also writes benchmarks/results/bench_gradients.png: each gradient's
time over the forward pass's, with its XLA temporaries.

Run:  python -m benchmarks.plot_benchmarks [--results DIR]
"""

from __future__ import annotations

import argparse
import json
import os


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=os.path.join("benchmarks", "results"))
    args = ap.parse_args()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    found = False
    for name, style in (("bench_simulate.json", "-"), ("bench_simulate_f64.json", "--")):
        path = os.path.join(args.results, name)
        if not os.path.exists(path):
            continue
        found = True
        with open(path) as fh:
            d = json.load(fh)
        rows = d["rows"]
        for key, label, color in (("steps_per_s", "one device", "C0"),
                                  ("sharded_steps_per_s", f"sharded over {d['devices']} devices", "C1"),
                                  ("vmap_steps_per_s", "vmap baseline", "C2")):
            pts = [(r["batch"], r[key]) for r in rows if key in r]
            if pts:
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, style, marker="o", color=color, label=f"{label}, {d['dtype']}")
    if not found:
        raise SystemExit(
            f"no bench_simulate*.json in {args.results}: run benchmarks/bench_simulate.py first"
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("batch size N (ten-second manoeuvres)")
    ax.set_ylabel("vehicle-steps per second")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("evjax RK4 rollouts, dt = 1 ms")
    out = os.path.join(args.results, "bench_simulate.png")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    print(f"wrote {out}")
    _plot_gradients(args.results, Figure, FigureCanvasAgg)


def _plot_gradients(results, Figure, FigureCanvasAgg):
    path = os.path.join(results, "bench_gradients.json")
    if not os.path.exists(path):
        return
    with open(path) as fh:
        d = json.load(fh)
    rows = [r for r in d["rows"] if r.get("over_forward") and r.get("run_s")]
    labels = [r["kind"] + (f", checkpoint {r['checkpoint']}" if r["kind"] == "grad" else "") for r in rows]
    fig = Figure(figsize=(8.0, 0.4 * len(rows) + 1.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    y = list(range(len(rows)))[::-1]
    ax.barh(y, [r["over_forward"] for r in rows], color="C0")
    for yi, r in zip(y, rows, strict=True):
        mb = (r.get("temp_bytes") or 0) / 1e6
        ax.text(r["over_forward"], yi, f"  {r['over_forward']:.2f}x, {mb:.0f} MB", va="center", fontsize=7)
    ax.axvline(4.0, color="C3", ls="--", lw=1, label="issue target (4x, reverse mode)")
    ax.set_yticks(y)
    ax.set_yticklabels(labels, fontsize=7)
    ax.set_xlabel("time / forward rollout of the same loss")
    ax.set_title(f"gradients of {d['batch']} x {d['steps']} steps, {d['params']} parameters, {d['dtype']}")
    ax.legend(fontsize=7, loc="lower right")
    out = os.path.join(results, "bench_gradients.png")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
