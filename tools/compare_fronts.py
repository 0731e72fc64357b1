"""Compare the Pareto fronts of several `mecflight pareto` runs on one set of axes.

    python tools/compare_fronts.py DIR [DIR ...] [--figure PATH.png]

Each DIR is the ``--out`` of a ``mecflight pareto`` run (same scenario, seed and
objectives). Prints, per run: its method, front size, the hypervolume on axes
normalised by the least and greatest value over the union of all fronts
(reference point 1.1 per axis, :func:`mecflight.fronts.compare_fronts`), and
whether its default-weight plan is dominated by a point of another run's front.
``--figure`` draws the fronts over each other, two panels: delay against
misses and delay against offloaded data (PNG and SVG).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from planner.errors import InputError
from planner.front import OBJECTIVES, objective_matrix

from mecflight.fronts import REFERENCE, compare_fronts, read_points


def _load(directory: Path) -> tuple[dict, list[dict], dict | None]:
    try:
        summary = json.loads((directory / "pareto.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise InputError(str(directory / "pareto.json"), "", "missing or unreadable: run mecflight pareto first") from None
    front = read_points(directory / "pareto.csv")
    default = next((r for r in read_points(directory / "points.csv") if r["kind"] == "default"), None)
    return summary, front, default


def _dominates(a, b) -> bool:
    return bool((a <= b).all() and (a < b).any())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", nargs="+", type=Path)
    parser.add_argument("--figure", type=Path, default=None, help="write the overlaid fronts (PNG and SVG)")
    args = parser.parse_args(argv)
    try:
        runs = {d: _load(d) for d in args.dirs}
    except InputError as exc:
        sys.stderr.write(f"{exc}\n")
        return 2
    objectives = next(iter(runs.values()))[0]["objectives"]
    if any(s["objectives"] != objectives for s, _, _ in runs.values()):
        sys.stderr.write("the runs explored different --objectives; compare like with like\n")
        return 2
    names = {d: f"{s['method']}" for d, (s, _, _) in runs.items()}
    hv, lo, hi = compare_fronts({names[d]: f for d, (_, f, _) in runs.items()}, objectives)
    print(f"objectives {','.join(objectives)}; axes normalised over the union of the fronts: "
          + ", ".join(f"{o} [{a:g}, {b:g}]" for o, a, b in zip(objectives, lo, hi))
          + f" (bits negated); reference point {REFERENCE} per axis")
    print("| method | points | front | hypervolume | default point dominated by another front |")
    print("|---|---|---|---|---|")
    for d, (summary, front, default) in sorted(runs.items(), key=lambda kv: -hv[names[kv[0]]]):
        beaten = "—"
        if default is not None and default["plan"]:
            mine = objective_matrix([default], objectives)[0]
            by = [f"{names[o]} p{r['point']}" for o, (_, f, _) in runs.items() if o != d
                  for r, v in zip(f, objective_matrix(f, objectives)) if _dominates(v, mine)]
            beaten = ("yes: " + ", ".join(by[:4]) + (" …" if len(by) > 4 else "")) if by else "no"
        print(f"| {names[d]} | {summary['points']} | {summary['front']} | {hv[names[d]]:.4f} | {beaten} |")
    if args.figure is not None:
        _figure(runs, names, args.figure)
        print(f"wrote {args.figure} and {args.figure.with_suffix('.svg')}")
    return 0


def _figure(runs, names, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    panels = (("delay", "misses"), ("delay", "bits"), ("delay", "energy"))
    markers = ("o", "s", "^", "D", "v", "P", "X")
    scale = {"delay": 1.0, "energy": 1e-3, "bits": 1e-9, "misses": 1.0}
    label = {"delay": "total delay (s)", "energy": "UAV energy (kJ)", "bits": "offloaded data (Gbit)",
             "misses": "deadline misses"}
    for k, (d, (_, front, default)) in enumerate(runs.items()):
        for ax, (a, b) in zip(axes, panels):
            ma, mb = OBJECTIVES[a][0], OBJECTIVES[b][0]
            rows = sorted(front, key=lambda r: r[ma])
            # The first run is drawn on top, filled; the others hollow with their own marker, so
            # fronts that coincide on a panel stay visible.
            (line,) = ax.plot([r[ma] * scale[a] for r in rows], [r[mb] * scale[b] for r in rows],
                              markers[k % len(markers)], label=names[d], markersize=8 - k, zorder=10 - k,
                              markerfacecolor=None if k == 0 else "none", linestyle="none")
            if default is not None and default["plan"]:
                ax.plot([default[ma] * scale[a]], [default[mb] * scale[b]], marker="*", markersize=15 - 2 * k,
                        color=line.get_color(), markeredgecolor="black", linestyle="none", zorder=20 - k)
    for ax, (a, b) in zip(axes, panels):
        ax.set_xlabel(label[a])
        ax.set_ylabel(label[b])
        ax.grid(True, alpha=0.3)
    axes[0].legend(frameon=False)
    fig.suptitle("non-dominated plans of each method (★: its default-weight plan, which may be dominated)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    fig.savefig(path.with_suffix(".svg"))


if __name__ == "__main__":
    sys.exit(main())
