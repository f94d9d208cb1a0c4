"""This checkout against another (an earlier commit in a worktree), case by case, interleaved in one run.

    python -m benchmarks.compare --baseline-root DIR --baseline-python PY [--device cpu|cuda] [--cases A,B]
                                 [--rounds 3] [--json OUT.jsonl]

Two versions of cloth_warp cannot share a process, so each round runs every case once per checkout, each in a
fresh process (``python -m benchmarks.run --cases CASE --rounds R``), alternating which goes first. Each
process also times Warp's reference cloth beside its own frame, so a second, drift-free comparison is the ratio
of the two speedups. Reported per case: the median frame time of each, their ratio (this / baseline: below 1
is faster) and the ratio of the speedups (above 1 is faster). Timings are reported here, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _one(python: str, root: str, device: str, case: str, inner: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.jsonl")
        cmd = [
            python,
            "-m",
            "benchmarks.run",
            "--device",
            device,
            "--cases",
            case,
            "--rounds",
            str(inner),
            "--json",
            out,
        ]
        subprocess.run(cmd, cwd=root, check=True, capture_output=True, text=True)
        records = [json.loads(line) for line in open(out)]
    found = [r for r in records if r["case"] == case]
    if len(found) != 1:
        # benchmarks.run skips a name it does not know (a --quick case, a size the device leaves out).
        print(f"benchmarks.compare: --cases {case!r} is not a case of benchmarks.run --device {device} in {root}",
              file=sys.stderr)  # fmt: skip
        sys.exit(2)
    return found[0]


def _git_head(root: str):
    out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True)
    return out.stdout.strip() or None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.compare", description=__doc__.splitlines()[0])
    parser.add_argument("--baseline-root", required=True, help="the other checkout (its benchmarks/ is run)")
    parser.add_argument("--baseline-python", required=True, help="a Python with the other checkout installed")
    parser.add_argument("--python", default=sys.executable, help="a Python with this checkout installed")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--cases", default="single-32,single-64,single-128,collide-128")
    parser.add_argument("--rounds", type=int, default=3, help="processes per side and case")
    parser.add_argument("--inner-rounds", type=int, default=3, help="interleaved rounds inside each process")
    parser.add_argument("--json", help="write one JSON object per case (JSON lines)")
    args = parser.parse_args(argv)

    sides = {"this": (args.python, ROOT), "baseline": (args.baseline_python, os.path.abspath(args.baseline_root))}
    results = []
    print(f"{'case':<16}{'this ms':>10}{'base ms':>10}{'ratio':>8}{'speedup ratio':>15}")
    for case in args.cases.split(","):
        runs = {name: [] for name in sides}
        for k in range(args.rounds):
            for name in sorted(sides, reverse=k % 2 == 1):  # alternate which side goes first
                runs[name].append(_one(*sides[name], args.device, case, args.inner_rounds))
        this = statistics.median(r["frame_ms_median"] for r in runs["this"])
        base = statistics.median(r["frame_ms_median"] for r in runs["baseline"])
        record = {
            "case": case,
            "device": runs["this"][0]["device"],
            "gpu": runs["this"][0].get("gpu"),
            "this_commit": runs["this"][0].get("commit"),
            "baseline_commit": runs["baseline"][0].get("commit") or _git_head(sides["baseline"][1]),
            "this_frame_ms": [r["frame_ms_median"] for r in runs["this"]],
            "baseline_frame_ms": [r["frame_ms_median"] for r in runs["baseline"]],
            "frame_ratio": this / base,
        }
        line = f"{case:<16}{this:>10.3f}{base:>10.3f}{this / base:>8.3f}"
        if all("speedup" in r for side in runs.values() for r in side):
            s_this = statistics.median(r["speedup"] for r in runs["this"])
            s_base = statistics.median(r["speedup"] for r in runs["baseline"])
            record.update(this_speedup=s_this, baseline_speedup=s_base, speedup_ratio=s_this / s_base)
            line += f"{s_this / s_base:>15.3f}"
        print(line, flush=True)
        results.append(record)
        if args.json:
            with open(args.json, "w") as f:
                f.writelines(json.dumps(r) + "\n" for r in results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
