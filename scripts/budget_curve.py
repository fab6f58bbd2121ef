#!/usr/bin/env python3
"""Evaluations against the held-out result of `nxtbal tune --robust` (issue 17 item 5).

Runs the tune for each budget and seed (`--set robot.tune.evaluations=N`,
`--set robot.tune.seed=S`), with the held-out scenarios fixed (`robot.tune.held_out_seed`, 1000 by
default: a TOML integer, as the seed-derived default is beyond i64), so that every run is judged
on the same held-out set and LQR's figures are the same in every row. Writes one CSV row per run
and an SVG of the held-out worst push survived (deg/s, larger is better) against the budget:
each seed's point (filled where the held-out check kept the swarm's gains), the median over the
seeds (the swarm is noisy: one seed's fragile optimum drags a mean), and LQR's line.
`--from-csv` redraws the SVG from a CSV written before.

    scripts/budget_curve.py --nxtbal target/release/nxtbal --config data/nxtway-gs.toml \\
        --csv docs/budget-curve.csv --svg docs/budget-curve.svg
"""

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import time

COLUMNS = [
    "evaluations", "seed", "physics_steps", "wall_s", "cpu_s",
    "tuned_worst_push_deg_s", "lqr_worst_push_deg_s",
    "tuned_delay_margin_ms", "lqr_delay_margin_ms",
    "tuned_reversals_per_s", "lqr_reversals_per_s",
    "tuned_falls", "lqr_falls", "kept_lqr", "failed_criteria",
]


def run_tune(nxtbal, config, evaluations, seed, held_out_seed, out_dir):
    args = [
        nxtbal, "tune", "--robust", "--config", config, "--json",
        "--set", f"robot.tune.evaluations={evaluations}",
        "--set", f"robot.tune.seed={seed}",
        "--set", f"robot.tune.held_out_seed={held_out_seed}",
    ]
    before = os.times()
    started = time.time()
    done = subprocess.run(args, cwd=out_dir, capture_output=True, text=True)
    wall = time.time() - started
    after = os.times()
    if done.returncode != 0:
        sys.exit(f"nxtbal failed ({' '.join(args)}):\n{done.stderr}")
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    j = json.loads(done.stdout)
    h = j["held_out"]
    t, l = h["tuned"], h["lqr"]
    return {
        "evaluations": evaluations, "seed": seed,
        "physics_steps": j["physics_steps"], "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "tuned_worst_push_deg_s": t["worst_push_deg_s"], "lqr_worst_push_deg_s": l["worst_push_deg_s"],
        "tuned_delay_margin_ms": t["delay_margin_ms"], "lqr_delay_margin_ms": l["delay_margin_ms"],
        "tuned_reversals_per_s": round(t["reversals_per_s"], 3),
        "lqr_reversals_per_s": round(l["reversals_per_s"], 3),
        "tuned_falls": t["falls"], "lqr_falls": l["falls"],
        "kept_lqr": h["kept_lqr"], "failed_criteria": " ".join(h["failed_criteria"]),
    }


def parse_row(r):
    """A CSV row back in the types `run_tune` gives."""
    out = dict(r)
    for k in ["evaluations", "seed", "physics_steps", "tuned_falls", "lqr_falls"]:
        out[k] = int(r[k])
    for k in COLUMNS[3:11]:
        out[k] = float(r[k])
    out["kept_lqr"] = r["kept_lqr"] == "True"
    return out


def svg(rows, title):
    """A small line chart: x the budget on a log axis, y the held-out worst push."""
    w, h, left, right, top, bottom = 640, 400, 60, 20, 40, 50
    budgets = sorted({r["evaluations"] for r in rows})
    ys = [r["tuned_worst_push_deg_s"] for r in rows] + [r["lqr_worst_push_deg_s"] for r in rows]
    y0, y1 = math.floor(min(ys) / 10) * 10, math.ceil(max(ys) / 10) * 10
    if y1 == y0:
        y1 = y0 + 10
    lx0, lx1 = math.log2(budgets[0]), math.log2(budgets[-1])
    span = (lx1 - lx0) or 1.0

    def px(b):
        return left + (math.log2(b) - lx0) / span * (w - left - right)

    def py(v):
        return top + (y1 - v) / (y1 - y0) * (h - top - bottom)

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
           f'font-family="sans-serif" font-size="12">',
           f'<rect width="{w}" height="{h}" fill="white"/>',
           f'<text x="{w / 2}" y="20" text-anchor="middle" font-size="14">{title}</text>']
    for v in range(int(y0), int(y1) + 1, 10):
        out.append(f'<line x1="{left}" x2="{w - right}" y1="{py(v):.1f}" y2="{py(v):.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{left - 6}" y="{py(v) + 4:.1f}" text-anchor="end">{v}</text>')
    for b in budgets:
        out.append(f'<line x1="{px(b):.1f}" x2="{px(b):.1f}" y1="{top}" y2="{h - bottom}" stroke="#eee"/>')
        out.append(f'<text x="{px(b):.1f}" y="{h - bottom + 16}" text-anchor="middle">{b}</text>')
    out.append(f'<text x="{w / 2}" y="{h - 12}" text-anchor="middle">evaluations (log scale)</text>')
    out.append(f'<text x="16" y="{h / 2}" text-anchor="middle" transform="rotate(-90 16 {h / 2})">'
               'held-out worst push survived, deg/s (larger is better)</text>')
    lqr = sum(r["lqr_worst_push_deg_s"] for r in rows) / len(rows)
    out.append(f'<line x1="{left}" x2="{w - right}" y1="{py(lqr):.1f}" y2="{py(lqr):.1f}" '
               'stroke="#c33" stroke-dasharray="6 4"/>')
    out.append(f'<text x="{w - right - 4}" y="{py(lqr) - 6:.1f}" text-anchor="end" fill="#c33">'
               f'LQR {lqr:.2f}</text>')
    for r in rows:
        fill = "#89b" if not r["kept_lqr"] else "white"
        out.append(f'<circle cx="{px(r["evaluations"]):.1f}" cy="{py(r["tuned_worst_push_deg_s"]):.1f}" '
                   f'r="4" fill="{fill}" stroke="#89b" stroke-width="1.5"/>')
    medians = []
    for b in budgets:
        vs = sorted(r["tuned_worst_push_deg_s"] for r in rows if r["evaluations"] == b)
        k = len(vs) // 2
        medians.append((b, vs[k] if len(vs) % 2 else (vs[k - 1] + vs[k]) / 2))
    path = " ".join(f"{px(b):.1f},{py(v):.1f}" for b, v in medians)
    out.append(f'<polyline points="{path}" fill="none" stroke="#235" stroke-width="2"/>')
    out.append(f'<text x="{left + 8}" y="{top + 14}" fill="#235">the swarm: median over the seeds '
               '(line), each seed (dots; filled: its gains kept)</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nxtbal", default="target/release/nxtbal")
    ap.add_argument("--config", default="data/nxtway-gs.toml")
    ap.add_argument("--budgets", default="250,500,1000,2000,4000,8000")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--held-out-seed", type=int, default=1000)
    ap.add_argument("--csv", default="docs/budget-curve.csv")
    ap.add_argument("--svg", default="docs/budget-curve.svg")
    ap.add_argument("--from-csv", help="only redraw the SVG from this CSV")
    a = ap.parse_args()
    title = f"tune --robust --config {os.path.basename(a.config)}: budget against the held-out result"
    if a.from_csv:
        with open(a.from_csv) as f:
            rows = [parse_row(r) for r in csv.DictReader(f)]
        with open(a.svg, "w") as f:
            f.write(svg(rows, title))
        return
    nxtbal, config = os.path.abspath(a.nxtbal), os.path.abspath(a.config)
    rows = []
    with tempfile.TemporaryDirectory() as out_dir:
        for b in [int(x) for x in a.budgets.split(",")]:
            for s in [int(x) for x in a.seeds.split(",")]:
                r = run_tune(nxtbal, config, b, s, a.held_out_seed, out_dir)
                print(", ".join(f"{k}={r[k]}" for k in COLUMNS), flush=True)
                rows.append(r)
    with open(a.csv, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=COLUMNS)
        wr.writeheader()
        wr.writerows(rows)
    with open(a.svg, "w") as f:
        f.write(svg(rows, title))


if __name__ == "__main__":
    main()
