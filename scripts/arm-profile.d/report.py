"""Maps per-PC instruction counts ("count pc" lines, from pccount.c) of a qemu-user
run to source: totals per innermost function, per source line, and the callers of
the heaviest helpers (addr2line -i; $ADDR2LINE names another, e.g. a cross
binutils' for the firmware). Usage: report.py BINARY COUNTS [LOAD_BASE]"""
import collections
import os
import subprocess
import sys

binary, counts_file = sys.argv[1], sys.argv[2]
base = int(sys.argv[3], 16) if len(sys.argv) > 3 else 0x40000000
rows = [line.split() for line in open(counts_file)]
rows = [(int(r[0]), int(r[1], 16)) for r in rows if len(r) == 2]
inside = [(c, a - base) for c, a in rows if base <= a < base + 0x8000000]
print(f"instructions: {sum(c for c, _ in rows):,} in all, {sum(c for c, _ in inside):,} in the binary")
query = "\n".join(f"{a:x}" for _, a in inside)
out = subprocess.run([os.environ.get("ADDR2LINE", "addr2line"), "-a", "-f", "-C", "-i", "-e", binary],
                     input=query, capture_output=True, text=True).stdout.split("\n")
chains, current, i = {}, None, 0
while i < len(out):
    line = out[i]
    if line.startswith("0x"):
        current = int(line, 16)
        chains[current] = []
        i += 1
        continue
    if current is not None and line:
        where = out[i + 1].split("/")[-1] if i + 1 < len(out) else ""
        chains[current].append((line, where))
        i += 2
        continue
    i += 1
functions, lines = collections.Counter(), collections.Counter()
for c, a in inside:
    chain = chains.get(a) or [("?", "?")]
    functions[chain[0][0][:90]] += c
    lines[chain[0][1][:60]] += c
print("\n-- innermost function")
for name, c in functions.most_common(20):
    print(f"{c:>14,}  {name}")
print("\n-- source line")
for name, c in lines.most_common(30):
    print(f"{c:>14,}  {name}")
print("\n-- callers of the five heaviest non-kernel helpers")
for name, _ in [f for f in functions.most_common(6)][1:]:
    callers = collections.Counter()
    for c, a in inside:
        chain = chains.get(a) or [("?", "?")]
        if chain[0][0][:90] == name:
            callers[" <- ".join(f"{f[:50]}@{w}" for f, w in chain[1:3])] += c
    print(name)
    for k, c in callers.most_common(3):
        print(f"  {c:>12,}  {k}")
