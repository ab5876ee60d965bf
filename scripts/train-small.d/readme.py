#!/usr/bin/env python3
"""Rewrites the README.md of the `small` training runs from their own records.

    scripts/train-small.d/readme.py [RUN ...]   # default: every run with a template

RUN is a folder name under fixtures/weights/ (small-train, small-finetune,
small-synthetic). The text is RUN.head.md (beside this file) with @STEPS@
replaced by the checkpoint's step and @TABLE@ by one row per validation: the
real-validation AbsRel (the lowest in bold), its delta<1.25, the error per
refinement iteration and the synthetic validation AbsRel of the same step, from
val-real.csv and val.csv. Run it before committing a checkpoint.
"""
import csv
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..", "..")


def write(run):
    """Writes fixtures/weights/RUN/README.md."""
    folder = os.path.join(ROOT, "fixtures", "weights", run)
    real = list(csv.DictReader(open(os.path.join(folder, "val-real.csv"))))
    syn = {r["step"]: r for r in csv.DictReader(open(os.path.join(folder, "val.csv")))}
    best = min(real, key=lambda r: float(r["abs_rel"])) if real else None
    rows = []
    for r in real:
        iters = ", ".join("%.3f" % float(x) for x in r["iter_abs_rel"].split(";"))
        s = syn.get(r["step"])
        value = "%.4f" % float(r["abs_rel"])
        rows.append(
            "| %s | %s | %.1f %% | %s | %s |"
            % (
                format(int(r["step"]), ","),
                "**%s**" % value if r is best else value,
                100 * float(r["delta1"]),
                iters,
                "%.4f" % float(s["abs_rel"]) if s else "-",
            )
        )
    steps = int(real[-1]["step"]) if real else 0
    head = open(os.path.join(HERE, run + ".head.md")).read()
    text = head.replace("@STEPS@", format(steps, ",") + " steps (the checkpoint)").replace(
        "steps (the checkpoint) steps", "steps (the checkpoint)"
    )
    text = text.replace("@TABLE@", "\n".join(rows))
    open(os.path.join(folder, "README.md"), "w").write(text)


def main():
    runs = sys.argv[1:] or sorted(
        name[: -len(".head.md")] for name in os.listdir(HERE) if name.endswith(".head.md")
    )
    for run in runs:
        write(run)


if __name__ == "__main__":
    main()
